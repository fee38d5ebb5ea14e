"""servo_axis_sim package."""
