# One particle evaluation of a tuning run, as the tuner recorded it.
uint8 STATUS_OK = 0             # evaluated on a valid window; fitness is meaningful
uint8 STATUS_INFEASIBLE = 1     # the gains were refused, an axis tripped, or the window was invalid
uint8 STATUS_FAILED = 2         # no result arrived within the retries
uint8 STATUS_UNSAFE = 3         # predicted stability margins below the limits: never set on an axis

std_msgs/Header header          # stamp: when the evaluation ended (node clock)
uint32 generation               # generation, 1-based
uint32 particle                 # particle within the generation, 0-based
uint32 evaluation               # running count of evaluations in this tuning, 1-based
AxisGains gains_x               # candidate gains for the X axis (applied unless STATUS_UNSAFE)
AxisGains gains_y               # candidate gains for the Y axis (applied unless STATUS_UNSAFE)
float64 fitness                 # RMS tracking error of eq. 11 [mm]; NaN unless STATUS_OK
float64 contour_error_max       # max |contour error| of the window [mm]; NaN unless STATUS_OK
uint8 status                    # STATUS_OK, STATUS_INFEASIBLE, STATUS_FAILED or STATUS_UNSAFE
string reason                   # why the evaluation is not STATUS_OK; empty otherwise
uint64 window_id                # the evaluator's window id (0 when no window was evaluated)
