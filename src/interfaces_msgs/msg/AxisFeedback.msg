# A block of samples from one simulated feed axis, answering one PathSetpoint block.
uint8 STATUS_OK = 0             # the drive is enabled and following
uint8 STATUS_TRIPPED = 1        # the drive tripped (see trip_reason) and holds its position

std_msgs/Header header          # stamp: simulated time of the first sample; frame_id: axis name
string axis                     # axis name: x or y
uint64 first_seq                # index of the first sample, equal to the answered setpoint block's
float64 sample_period           # time between consecutive samples [s]
float64[] command_position      # position command per sample [mm]
float64[] feedback_position     # measured feedback position per sample (encoder or scale) [mm]
float64[] following_error       # command_position - feedback_position per sample [mm]
float64[] table_position        # table position per sample as a linear scale reads it (the
                                # ground truth at the table, whatever the loop's feedback) [mm]
float64[] velocity              # measured feedback velocity per sample [mm/s]
float64[] drive_output          # velocity-loop output (torque command) per sample, saturated [V]
AxisGains gains                 # feedback gains in effect for every sample of this block
uint64 gain_revision            # increments whenever accepted gains change; constant gains keep it
uint8 status                    # STATUS_OK or STATUS_TRIPPED (for the whole block)
string trip_reason              # why the drive tripped; empty when status is STATUS_OK
