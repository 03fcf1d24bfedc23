"""Navigation: deciding what to do next from a pose and a map (paper section 4.3).

``localize`` (Algorithm A4: the closest frontal keyframe, or one passed), ``routing``
(Dijkstra, edge removal, replanning), ``navigator`` (Algorithm A5 as a pure state machine),
``mission`` (localize, plan, follow, relocalize: one navigation task around the navigator),
``policy`` (the MLP that maps a relative pose to forward / left / right / update),
``obstacle`` (the frontal depth test), ``retrace`` (manual path retracing, section 4.1.3, for
training rows) and ``events`` (the planner's events as one-line text).

May import: perception, ``topnav.params``, ``topnav.files``. No Zenoh, no processes, nothing
from transport, viewers, tasks, the CLI, the benches or the simulator; the state machines
(``localize``, ``routing``, ``navigator``, ``mission``) also do no I/O.
"""
