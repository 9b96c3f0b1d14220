# Internal signals of one axis controller at one tick (controller -> recorder).
# Errors are in SI units (m, m/s); the sliding variable s is in the controller's
# length unit per second (see the length_unit parameter), as are f_hat and g_hat.
std_msgs/Header header
uint64 tick
string axis            # x or y
string controller      # sgn, sat or afsmc
float64 reference      # y_m [m]
float64 e              # y_m - x [m]
float64 e_dot          # d/dt (y_m - x) [m/s]
float64 s              # -(k1 e + e_dot), controller units
float64 f_hat          # theta_f^T xi
float64 g_hat          # theta_g^T xi
float64 u_switch       # switching term u_p (eta sgn s, eta sat(s/Delta) or theta_p^T psi)
float64 current        # commanded i_q* [A]
float64 theta_f_norm
float64 theta_g_norm
float64 theta_p_norm
float64 compute_time   # time spent in the control law [s]
