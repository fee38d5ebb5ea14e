"""
The names every package of the graph uses (no ROS import).

Node and topic names are relative to the table's namespace (docs/architecture.md, "The
graph"); gain arrays follow :data:`AXES` x :data:`GAIN_NAMES`.
"""

AXES = ('x', 'y')
"""The table's axes, in the order of every per-axis array and gain vector."""

GAIN_NAMES = ('kpp', 'kvp', 'kvi')
"""The feedback gains of one axis, in the order of every gain array: [1/s, V*s/mm, V/mm]."""

AXIS_NODES = {'x': 'x/axis_sim', 'y': 'y/axis_sim'}
"""Names of the two axis nodes relative to the table's namespace."""

TRAJECTORY_NODE = 'trajectory'
EVALUATOR_NODE = 'contour_evaluator'
TUNER_NODE = 'ipso_tuner'
"""Names of the table's other nodes, relative to its namespace."""

SETPOINT_TOPIC = 'path_setpoint'
"""The setpoint stream, relative to the trajectory's (the table's) namespace; each axis node
subscribes to it by this relative name, remapped to the table's topic."""

DEMAND_TOPIC = 'sample_demand'
"""The evaluator's ``SampleDemand`` (latched), relative to the table's namespace: the samples a
demand-paced trajectory publishes up to."""

DIAGNOSTICS_TOPIC = 'diagnostics'
"""The graph's diagnostics, relative to the table's namespace (the axes reach it by a remap)."""
