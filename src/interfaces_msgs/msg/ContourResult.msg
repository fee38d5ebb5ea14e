# The evaluation of one circle period (or one requested window of one period's length).
std_msgs/Header header          # stamp: simulated time of the last sample
uint64 window_id                # 0 for the periodic result of a circle period; else the
                                # evaluator's count of EvaluateWindow goals (1, 2, ...; from 1
                                # again after a restart: the goal id identifies a goal)
int64 period_index              # circle period of the first sample
uint64 first_seq                # index of the first sample in the window
uint64 last_seq                 # index of the last sample in the window
uint32 sample_count             # samples evaluated (N_sample of eq. 11)
bool valid                      # false: the metrics below are NaN and must not be used
string reason                   # why the window is invalid; empty when valid
AxisGains gains_x               # X-axis gains in effect (of the first sample)
AxisGains gains_y               # Y-axis gains in effect (of the first sample)
bool gains_constant             # true when neither axis's gains changed inside the window
float64 fitness                 # paper eq. 11 as RMS tracking error sqrt(mean(ex^2 + ey^2)) [mm]
float64 fitness_mean_square     # paper eq. 11 literally, mean(ex^2 + ey^2) [mm^2]
float64 contour_error_max       # max |radial deviation| from the commanded circle [mm]
float64 contour_error_rms       # RMS radial deviation [mm]
float64 circular_deviation      # ISO 230-4: max - min distance from the least-squares centre [mm]
float64 worst_contour_angle     # angle of the largest |radial deviation| on the circle [rad]
float64 follow_error_max_x      # max |following error|, X axis [mm]
float64 follow_error_max_y      # max |following error|, Y axis [mm]
float64 follow_error_rms_x      # RMS following error, X axis [mm]
float64 follow_error_rms_y      # RMS following error, Y axis [mm]
float64 table_fitness           # eq. 11 as RMS, with the table position (linear-scale reading)
                                # in place of the loop feedback [mm]; NaN when not measured
float64 table_contour_error_max # max |radial deviation| of the table from the circle [mm]
float64 table_contour_error_rms # RMS radial deviation of the table [mm]
