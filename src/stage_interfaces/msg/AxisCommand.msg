# The command of one axis for one control tick (controller -> drive).
std_msgs/Header header
uint64 tick            # the tick k whose state this command answers
float64 current        # q-axis current reference i_q* [A]
float64 force          # the corresponding force Kt * i_q* [N]
