# One sample of the reference contour, for both axes (planner -> controllers).
# SI units (REP 103): m, m/s, m/s^2. header.stamp is the time the sample is due.
std_msgs/Header header
uint64 tick            # control tick index k (t = k * Ts)
float64 x              # y_m of the x axis [m]
float64 y              # y_m of the y axis [m]
float64 vx             # [m/s]
float64 vy             # [m/s]
float64 ax             # [m/s^2]
float64 ay             # [m/s^2]
string contour         # star, circle, four_leaf, window
bool last              # true on the final sample of the contour
