"""The dataflow file (dataflow.yaml) and the supervisor that runs its operators.

One module per concern: ``table`` (what each operator subscribes to and publishes),
``config`` (the loaded flow as data), ``loading`` (YAML, overrides, checks), ``network``
(endpoint and TLS rules), ``supervisor`` (processes). Import from here.

A dataflow file says which operators run, on which machine, with which
parameters, and where the Zenoh hub listens (after dora-rs dataflow files and
Zenoh-Flow descriptors)::

    version: 1
    robot: robot                      # key prefix topnav/<robot>
    zenoh:
      endpoint: tcp/127.0.0.1:7447    # the hub: every operator connects here
      hub: local                      # whose launcher listens on the endpoint (default local)
      listen:                         # per machine, where its operators listen (port 0)
        local: [tcp/127.0.0.1:0]
    machines:
      local: {host: 127.0.0.1}        # default: everything on this machine
      # gpu: {host: 192.168.1.20, remote: true, certificate: certs/gpu.pem,
      #       private_key: certs/gpu.key}
    supervisor:                       # restart and shutdown policy (defaults shown)
      backoff_initial_s: 0.5          # first restart delay; doubles per recent restart
      backoff_max_s: 10.0             # ... up to this
      max_restarts: 5                 # give up after this many restarts ...
      restart_window_s: 60.0          # ... within this many seconds
      stop_timeout_s: 5.0             # SIGINT, wait this long, then SIGTERM,
      term_timeout_s: 3.0             # wait this long, then SIGKILL
    operators:
      camera: {machine: local, params: {scene: apartment, seed: 0}}
      teleop: {autostart: false}      # started only when --only names it
      ticker:                         # an operator of your own
        module: tests/fake_operators/ticker.py   # or a dotted module name
        outputs: [test/tick]

Each operator entry takes ``machine`` (default ``local``), ``params``,
``module`` (default ``topnav.operators.<name>``; a ``.py`` path is relative to
the file and runs as ``python PATH``), ``restart`` (default true: a crash is
restarted with back-off; false: a crash is final), ``autostart`` (default
true) and, for an operator that is not in :data:`OPERATORS`, its ``inputs``,
``outputs``, ``queries`` and ``serves`` key expressions (under the prefix).

Parameters: an operator module declares ``PARAMS`` (name -> default) and may
declare ``REQUIRED`` (names the dataflow must set). The file's values are
checked against them (unknown name, wrong type, missing required one) by
importing the module, so operator modules must be cheap to import (heavy
libraries are imported inside ``main``). The operator gets only the values the
file sets, as ``--params JSON``; it fills in its own defaults.

Network: every endpoint is on loopback unless its machine says
``remote: true``; links that leave a machine must be ``tls/`` or ``quic/``.
Those need ``zenoh.tls: {root_ca: PEM}`` (the CA that signed every machine's
certificate) and, on each machine that listens on such an endpoint, its
``certificate`` and ``private_key`` (PEM; paths relative to the dataflow
file). They go into every session's link settings on that machine, since peers
also connect to the addresses gossip tells them about. Relative paths in
parameters are relative to the launcher's working directory.

Supervision: an operator that exits 0 is finished and stays down; any other
exit is a crash, restarted after ``min(backoff_initial_s * 2**k, backoff_max_s)``
where k is the number of its restarts in the last ``restart_window_s``; once
k reaches ``max_restarts`` the supervisor gives up on it (``topnav run`` then
exits 1). Operators run in their own sessions (process groups) so that a
Ctrl-C reaches only the supervisor, which stops them in order: SIGINT, SIGTERM,
SIGKILL. An operator whose spec says ``terminal`` (teleop) keeps the
launcher's stdin.
"""

from topnav.transport.dataflow.config import (
    DEFAULT_LISTEN,
    DEFAULT_MACHINE,
    Dataflow,
    DataflowError,
    Machine,
    OperatorConfig,
    SupervisorError,
    SupervisorPolicy,
)
from topnav.transport.dataflow.loading import load_dataflow, with_overrides, with_params
from topnav.transport.dataflow.network import parse_endpoint, validate
from topnav.transport.dataflow.supervisor import Supervisor, SupervisorEvent, format_table
from topnav.transport.dataflow.table import OPERATOR_PACKAGE, OPERATORS, OperatorSpec

__all__ = [
    "DEFAULT_LISTEN", "DEFAULT_MACHINE", "OPERATORS", "OPERATOR_PACKAGE", "Dataflow",
    "DataflowError", "Machine", "OperatorConfig", "OperatorSpec", "Supervisor",
    "SupervisorError", "SupervisorEvent", "SupervisorPolicy", "format_table", "load_dataflow",
    "parse_endpoint", "validate", "with_overrides", "with_params",
]
