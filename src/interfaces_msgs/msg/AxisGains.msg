# The three tuned feedback gains of one feed axis (paper Fig. 1, Table 1).
float64 kpp  # position-loop proportional gain [1/s]
float64 kvp  # velocity-loop proportional gain [V*s/mm]
float64 kvi  # velocity-loop integral gain, parallel form Kvp + Kvi/s [V/mm]
