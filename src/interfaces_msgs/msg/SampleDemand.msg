# The setpoint samples the contour evaluator still needs (topic sample_demand, latched).
# A trajectory with real_time_factor 0 and pace_by_demand true publishes no sample beyond
# last_seq once its lead-in and first circle period are out, so simulated time stands still
# while nobody needs samples (the tuner setting gains, thinking, measuring).
std_msgs/Header header          # stamp: wall-clock time of the change; frame_id: table
int64 last_seq                  # highest sample index (PathSetpoint first_seq + k) still needed; -1: none;
                                # int64 max: a window is requested, and no setpoint arrived for 2 s
                                # nor ever (the evaluator restarted while the stream stood still)
