"""IPSO / standard-PSO gain tuning of the X-Y table: optimizer core, run log and tuner node."""
