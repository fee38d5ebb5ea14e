# A block of one or more consecutive interpolator samples for both axes of the X-Y table.
# Sample k of the block has index first_seq + k and time (first_seq + k) * sample_period.
std_msgs/Header header          # stamp: simulated time of the first sample; frame_id: table
uint64 first_seq                # index of the first sample in this block (0 = first sample of the run)
float64 sample_period           # time between consecutive samples [s]
# Circle geometry, repeated in every block so a late subscriber can evaluate without a handshake.
float64 center_x                # circle centre, X [mm]
float64 center_y                # circle centre, Y [mm]
float64 radius                  # circle radius [mm]
float64 feed                    # path speed on the circle [mm/min]
int8 direction                  # +1 counter-clockwise, -1 clockwise
uint64 circle_start_seq         # index of the first sample after the lead-in (start of period 0)
uint32 samples_per_period       # samples in one circle period (round(2*pi*radius/speed/sample_period))
int64 period_index              # circle period of the first sample; -1 while in the lead-in
float64 phase                   # angle of the first sample's point on the circle [rad], 0 = +X
float64[] x                     # X position command per sample [mm]
float64[] y                     # Y position command per sample [mm]
float64[] vx                    # X velocity command per sample [mm/s]
float64[] vy                    # Y velocity command per sample [mm/s]
float64[] ax                    # X acceleration command per sample [mm/s^2]
float64[] ay                    # Y acceleration command per sample [mm/s^2]
