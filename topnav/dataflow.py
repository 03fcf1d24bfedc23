"""The dataflow file (dataflow.yaml) and the supervisor that runs its operators.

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

from __future__ import annotations

import copy
import importlib
import importlib.util
import ipaddress
import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from topnav.bus import DEFAULT_ROBOT, TlsFiles, prefix_for
from topnav.runtime import (
    RUN_ENV,
    SUPERVISOR_PID_ENV,
    ParameterError,
    coerce_param,
    parse_set,
)

log = logging.getLogger("topnav.dataflow")

VERSION = 1
DEFAULT_MACHINE = "local"
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
OPERATOR_PACKAGE = "topnav.operators"


# --------------------------------------------------------------------------- operator table


@dataclass(frozen=True)
class OperatorSpec:
    """What one operator subscribes to, publishes, queries and serves (keys under the prefix)."""

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    # Inputs only some modes read (a retrace's labels): a file may have no publisher of them.
    optional_inputs: tuple[str, ...] = ()
    terminal: bool = False  # reads keys from the launcher's terminal
    summary: str = ""


# The one publish/subscribe table of the system (docs/architecture.md, "Key expressions").
OPERATORS: dict[str, OperatorSpec] = {
    "camera": OperatorSpec(
        inputs=("cmd/action",), outputs=("camera/rgbd",),
        summary="pybullet scene and agent: renders RGB-D frames, executes commands"),
    "embedding": OperatorSpec(
        inputs=("camera/rgbd",), outputs=("perception/embedding",),
        summary="global CNN embedding of each frame"),
    "registration": OperatorSpec(
        inputs=("camera/rgbd", "planner/keyframe"),
        outputs=("perception/registration", "perception/localization"),
        queries=("map/**",),
        summary="relative pose of each frame to the active keyframe (or to candidates)"),
    "policy": OperatorSpec(
        inputs=("perception/registration",), outputs=("policy/action",),
        summary="the MLP navigator"),
    "watchdog": OperatorSpec(
        inputs=("camera/rgbd",), outputs=("watchdog/obstacle",),
        summary="frontal obstacle test on depth"),
    "planner": OperatorSpec(
        inputs=("camera/rgbd", "perception/embedding", "perception/registration",
                "perception/localization", "policy/action", "watchdog/obstacle",
                "cmd/action", "expert/label"),  # a retrace's labels (human, expert)
        outputs=("cmd/action", "planner/event", "planner/keyframe"),
        queries=("map/**",), optional_inputs=("expert/label",),
        summary="decides: localization, Dijkstra, the A5 navigator, relocalization"),
    "map": OperatorSpec(
        serves=("map/**",),
        summary="serves a map's (or memory's) graph, embeddings and keyframe images"),
    "expert": OperatorSpec(
        inputs=("camera/rgbd", "planner/keyframe"), outputs=("cmd/action", "expert/label"),
        summary="scripted driver (teaching) or labeller (retracing) from the ground truth"),
    "recorder": OperatorSpec(inputs=("**",), summary="writes every sample to MCAP"),
    "recorded_camera": OperatorSpec(
        inputs=("cmd/action",), outputs=("camera/rgbd",),
        summary="a recording's camera frames, lock-step, in the camera's place (topnav replay)"),
    "teleop": OperatorSpec(outputs=("cmd/action",), terminal=True,
                           summary="keyboard driving in a terminal"),
}

_RESERVED_NAMES = {"robot", "zenoh", "supervisor", "version", "machines", "operators"}
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_TOP_KEYS = ("version", "robot", "zenoh", "machines", "supervisor", "operators")
_ZENOH_KEYS = ("endpoint", "hub", "listen", "tls")
_TLS_KEYS = ("root_ca",)
_MACHINE_KEYS = ("host", "remote", "certificate", "private_key")
_OPERATOR_KEYS = ("machine", "module", "params", "restart", "autostart",
                  "inputs", "outputs", "queries", "serves")
_PROTOCOLS = ("tcp", "tls", "quic")
_SECURE = ("tls", "quic")


# --------------------------------------------------------------------------- data


class DataflowError(ValueError):
    """A dataflow file that cannot be used; the text names the file and every problem."""

    def __init__(self, path: str | Path, problems: Iterable[str]) -> None:
        self.path = str(path)
        self.problems = list(problems)
        if len(self.problems) == 1:
            text = f"{self.path}: {self.problems[0]}"
        else:
            text = f"{self.path}: {len(self.problems)} problems:\n" + "\n".join(
                f"  - {p}" for p in self.problems)
        super().__init__(text)


class SupervisorError(RuntimeError):
    """The supervisor cannot start (hub endpoint busy, bad selection)."""


@dataclass(frozen=True)
class Machine:
    name: str
    host: str = "127.0.0.1"
    remote: bool = False
    certificate: str | None = None  # PEM, for its tls/ and quic/ listen endpoints
    private_key: str | None = None


@dataclass(frozen=True)
class SupervisorPolicy:
    """Restart back-off and shutdown timeouts (see the module docstring)."""

    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0
    max_restarts: int = 5
    restart_window_s: float = 60.0
    stop_timeout_s: float = 5.0
    term_timeout_s: float = 3.0

    def backoff(self, recent_restarts: int) -> float:
        """Delay before the next restart, given the restarts in the current window."""
        return min(self.backoff_initial_s * 2.0 ** recent_restarts, self.backoff_max_s)


@dataclass(frozen=True)
class OperatorConfig:
    """One operator of a dataflow, resolved: module, machine, parameters, keys."""

    name: str
    module: str  # dotted module name, or the absolute path of a .py file
    machine: str
    params: dict[str, Any]  # the values the file sets (after overrides), coerced
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    restart: bool = True
    autostart: bool = True
    terminal: bool = False

    @property
    def is_script(self) -> bool:
        return self.module.endswith(".py")


@dataclass(frozen=True)
class Dataflow:
    """A loaded, validated dataflow file."""

    path: Path
    robot: str
    endpoint: str
    hub: str
    listen: dict[str, tuple[str, ...]]
    machines: dict[str, Machine]
    operators: dict[str, OperatorConfig]
    tls_root_ca: str | None = None  # CA certificate of tls/ and quic/ links (absolute path)
    supervisor: SupervisorPolicy = field(default_factory=SupervisorPolicy)
    check_modules: bool = True
    # The file as read, overrides applied, and which (operator, parameter) came from --set.
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    overridden: dict[tuple[str, str], str] = field(default_factory=dict, repr=False,
                                                   compare=False)

    @property
    def prefix(self) -> str:
        return prefix_for(self.robot)

    def key(self, name: str) -> str:
        """The full key expression of ``name`` (relative to the prefix)."""
        return f"{self.prefix}/{name}"

    def with_overrides(self, overrides: Mapping[str, Any] | Iterable[str]) -> Dataflow:
        """A copy with ``OP.PARAM``, ``robot``, ``zenoh.KEY`` or ``supervisor.KEY`` set."""
        raw, where = _apply_overrides(self.raw, self.overridden, overrides, self.path)
        return _build(raw, self.path, self.check_modules, where)

    def with_params(self, **by_operator: Mapping[str, Any]) -> Dataflow:
        """A copy with parameters set per operator.

        ``df.with_params(camera={"scene": "castle"}, map={"path": "memories/x"})``
        """
        return self.with_overrides({
            f"{op}.{name}": value
            for op, values in by_operator.items() for name, value in values.items()
        })

    def listen_for(self, machine: str) -> tuple[str, ...]:
        return self.listen.get(machine, DEFAULT_LISTEN)

    def tls_for(self, machine: str) -> TlsFiles | None:
        """The TLS files of sessions on ``machine`` (None: the file sets no ``zenoh.tls``)."""
        if self.tls_root_ca is None:
            return None
        m = self.machines[machine]
        return TlsFiles(self.tls_root_ca, m.certificate, m.private_key)

    def described(self) -> dict[str, Any]:
        """The run as data: robot and each operator's module, machine and parameters."""
        return {"robot": self.robot, "operators": {
            name: {"module": op.module, "machine": op.machine, "params": op.params}
            for name, op in self.operators.items()}}

    def select(self, machine: str = DEFAULT_MACHINE,
               only: Iterable[str] | None = None) -> list[OperatorConfig]:
        """The operators to start on ``machine``: its autostart ones, or those in ``only``."""
        if machine not in self.machines:
            raise SupervisorError(
                f"{self.path}: unknown machine {machine!r}; machines: {sorted(self.machines)}")
        if only is None:
            return [op for op in self.operators.values()
                    if op.machine == machine and op.autostart]
        chosen = []
        for name in only:
            op = self.operators.get(name)
            if op is None:
                raise SupervisorError(
                    f"{self.path}: --only {name!r}: no such operator; operators: "
                    f"{sorted(self.operators)}")
            if op.machine != machine:
                raise SupervisorError(
                    f"{self.path}: --only {name!r}: it runs on machine {op.machine!r}, "
                    f"not {machine!r}")
            chosen.append(op)
        return chosen

    def command(self, name: str, python: str = sys.executable) -> list[str]:
        """The command line that starts operator ``name``."""
        op = self.operators[name]
        cmd = [python, op.module] if op.is_script else [python, "-m", op.module]
        params = op.params
        if op.inputs == ("**",):
            # What records the run keeps how it was made (topnav replay runs it again).
            params = {**params, "dataflow": self.described()}
        cmd += ["--endpoint", self.endpoint, "--prefix", self.prefix,
                "--params", json.dumps(params, sort_keys=True)]
        for endpoint in self.listen_for(op.machine):
            cmd += ["--listen", endpoint]
        tls = self.tls_for(op.machine)
        if tls is not None:
            cmd += ["--tls-root-ca", tls.root_ca]
            if tls.certificate is not None and tls.private_key is not None:
                cmd += ["--tls-certificate", tls.certificate, "--tls-private-key", tls.private_key]
        return cmd


# --------------------------------------------------------------------------- loading


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate mapping keys (PyYAML keeps the last one silently)."""


def _construct_unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode,
                              deep: bool = False) -> dict[Any, Any]:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping)


def load_dataflow(
    path: str | Path,
    overrides: Mapping[str, Any] | Iterable[str] | None = None,
    *,
    check_modules: bool = True,
) -> Dataflow:
    """Read, override and validate a dataflow file.

    ``overrides``: ``{"camera.scene": "castle"}`` or ``["camera.scene=castle"]``
    (also ``robot``, ``zenoh.endpoint``, ``supervisor.max_restarts`` ...).
    ``check_modules=False`` skips importing operator modules (no parameter check).
    Raises :class:`DataflowError` naming the file and every problem found.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise DataflowError(path, [f"cannot read the file: {exc.strerror or exc}"]) from None
    except UnicodeDecodeError as exc:
        raise DataflowError(path, [f"not a UTF-8 text file (byte {exc.start}: "
                                   f"{exc.reason})"]) from None
    try:
        raw = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise DataflowError(path, [f"not valid YAML: {exc}"]) from None
    if not isinstance(raw, dict):
        raise DataflowError(path, [f"expected a mapping at the top, got {type(raw).__name__}"])
    raw, where = _apply_overrides(raw, {}, overrides or {}, path)
    return _build(raw, path, check_modules, where)


def _apply_overrides(
    raw: dict[str, Any], where: Mapping[tuple[str, str], str],
    overrides: Mapping[str, Any] | Iterable[str], path: Path,
) -> tuple[dict[str, Any], dict[tuple[str, str], str]]:
    """``raw`` with the overrides written in; ``where`` maps (op, param) to its ``--set`` text."""
    raw, where = copy.deepcopy(raw), dict(where)
    if not isinstance(overrides, Mapping):
        try:
            overrides = parse_set(list(overrides))
        except ParameterError as exc:
            raise DataflowError(path, [str(exc)]) from None
    problems = []
    for dotted, value in overrides.items():
        parts = dotted.split(".")
        operators = raw.get("operators")
        if parts == ["robot"]:
            raw["robot"] = value
        elif len(parts) == 2 and parts[0] in ("zenoh", "supervisor"):
            section = raw.setdefault(parts[0], {})
            if not isinstance(section, dict):
                problems.append(f"--set {dotted}: section {parts[0]!r} is not a mapping")
                continue
            section[parts[1]] = value
        elif len(parts) == 2 and all(parts):
            if not isinstance(operators, dict) or parts[0] not in operators:
                known = sorted(operators) if isinstance(operators, dict) else []
                problems.append(f"--set {dotted}: no operator {parts[0]!r} in the file; "
                                f"operators: {known}")
                continue
            entry = operators[parts[0]]
            if entry is None:
                entry = operators[parts[0]] = {}
            if not isinstance(entry, dict):
                continue  # reported by _build
            params = entry.setdefault("params", {})
            if isinstance(params, dict):
                params[parts[1]] = value
                where[(parts[0], parts[1])] = f"--set {dotted}"
        else:
            problems.append(f"--set {dotted}: expected OPERATOR.PARAM, robot, zenoh.KEY "
                            "or supervisor.KEY")
    if problems:
        raise DataflowError(path, problems)
    return raw, where


def _unknown(keys: Iterable[Any], allowed: Iterable[str], where: str) -> list[str]:
    allowed = tuple(allowed)
    return [f"{where}: unknown key {k!r}; expected one of {list(allowed)}"
            for k in keys if k not in allowed]


def _key_list(value: Any, where: str, problems: list[str]) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(k, str) and k for k in value):
        problems.append(f"{where}: expected a list of key expressions")
        return ()
    return tuple(value)


def _bool(value: Any, where: str, problems: list[str], default: bool) -> bool:
    if value is None:
        return default
    if not isinstance(value, bool):
        problems.append(f"{where}: {value!r} is not true or false")
        return default
    return value


def _build(raw: dict[str, Any], path: Path, check_modules: bool,
           where: dict[tuple[str, str], str]) -> Dataflow:
    problems: list[str] = _unknown(raw, _TOP_KEYS, "top level")

    version = raw.get("version")
    if version != VERSION:
        problems.append(f"version: {version!r}, expected {VERSION}")

    robot = raw.get("robot", DEFAULT_ROBOT)
    try:
        prefix_for(robot if isinstance(robot, str) else "")
    except ValueError as exc:
        problems.append(f"robot: {exc}")

    machines = _parse_machines(raw.get("machines"), path, problems)
    zenoh = raw.get("zenoh") or {}
    if not isinstance(zenoh, dict):
        problems.append("zenoh: expected a mapping")
        zenoh = {}
    problems += _unknown(zenoh, _ZENOH_KEYS, "zenoh")
    endpoint = zenoh.get("endpoint", "tcp/127.0.0.1:7447")
    if not isinstance(endpoint, str):
        problems.append(f"zenoh.endpoint: {endpoint!r} is not an endpoint string")
        endpoint = ""
    default_hub = DEFAULT_MACHINE if DEFAULT_MACHINE in machines or not machines \
        else next(iter(machines))
    hub = zenoh.get("hub", default_hub)
    if hub not in machines:
        problems.append(f"zenoh.hub: unknown machine {hub!r}; machines: {sorted(machines)}")
    listen = _parse_listen(zenoh.get("listen"), machines, problems)
    tls_root_ca = _parse_tls(zenoh.get("tls"), path, problems)
    policy = _parse_policy(raw.get("supervisor"), problems)

    operators: dict[str, OperatorConfig] = {}
    entries = raw.get("operators")
    if not isinstance(entries, dict) or not entries:
        problems.append("operators: expected a mapping of operator name -> settings")
        entries = {}
    for name, entry in entries.items():
        op = _parse_operator(name, entry, path, machines, check_modules, where, problems)
        if op is not None:
            operators[name] = op

    if problems:
        raise DataflowError(path, problems)
    dataflow = Dataflow(
        path=path, robot=robot, endpoint=endpoint, hub=hub, listen=listen,
        machines=machines, operators=operators, tls_root_ca=tls_root_ca, supervisor=policy,
        check_modules=check_modules, raw=raw, overridden=where,
    )
    validate(dataflow)
    return dataflow


def _pem_file(value: Any, path: Path, where: str, problems: list[str]) -> str | None:
    """An existing PEM file named by ``value``, relative to the dataflow file's folder."""
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        problems.append(f"{where}: expected the path of a PEM file")
        return None
    file = (path.parent / value).resolve()
    if not file.is_file():
        problems.append(f"{where}: {value!r} ({file}) is not a file")
        return None
    return str(file)


def _parse_tls(value: Any, path: Path, problems: list[str]) -> str | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        problems.append("zenoh.tls: expected a mapping {root_ca: PEM file}")
        return None
    problems += _unknown(value, _TLS_KEYS, "zenoh.tls")
    if "root_ca" not in value:
        problems.append("zenoh.tls.root_ca: required (the CA that signed the machines' "
                        "certificates)")
    return _pem_file(value.get("root_ca"), path, "zenoh.tls.root_ca", problems)


def _parse_machines(value: Any, path: Path, problems: list[str]) -> dict[str, Machine]:
    if value is None:
        return {DEFAULT_MACHINE: Machine(DEFAULT_MACHINE)}
    if not isinstance(value, dict) or not value:
        problems.append("machines: expected a mapping of machine name -> {host, remote}")
        return {}
    machines = {}
    for name, entry in value.items():
        where = f"machines.{name}"
        entry = entry or {}
        if not isinstance(name, str) or not _NAME.match(name):
            problems.append(f"{where}: machine names are lower-case identifiers")
            continue
        if not isinstance(entry, dict):
            problems.append(f"{where}: expected a mapping {{host, remote}}")
            continue
        problems += _unknown(entry, _MACHINE_KEYS, where)
        host = entry.get("host", "127.0.0.1")
        if not isinstance(host, str) or not host:
            problems.append(f"{where}.host: expected a host name or address")
            continue
        remote = _bool(entry.get("remote"), f"{where}.remote", problems, False)
        if not remote and not _is_loopback(host):
            problems.append(f"{where}.host: {host!r} is not on loopback; a machine reached "
                            "over the network must say remote: true")
        pems = {key: _pem_file(entry.get(key), path, f"{where}.{key}", problems)
                for key in ("certificate", "private_key")}
        if (entry.get("certificate") is None) != (entry.get("private_key") is None):
            problems.append(f"{where}: certificate and private_key go together")
        machines[name] = Machine(name, host, remote, **pems)
    return machines


def _parse_listen(value: Any, machines: Mapping[str, Machine],
                  problems: list[str]) -> dict[str, tuple[str, ...]]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        problems.append("zenoh.listen: expected a mapping of machine name -> [endpoints]")
        return {}
    out = {}
    for name, endpoints in value.items():
        where = f"zenoh.listen.{name}"
        if name not in machines:
            problems.append(f"{where}: unknown machine {name!r}; machines: {sorted(machines)}")
            continue
        if isinstance(endpoints, str):
            endpoints = [endpoints]
        if not isinstance(endpoints, list) or not endpoints or not all(
                isinstance(e, str) for e in endpoints):
            problems.append(f"{where}: expected a list of endpoints")
            continue
        out[name] = tuple(endpoints)
    return out


def _parse_policy(value: Any, problems: list[str]) -> SupervisorPolicy:
    if value is None:
        return SupervisorPolicy()
    if not isinstance(value, dict):
        problems.append("supervisor: expected a mapping")
        return SupervisorPolicy()
    defaults = SupervisorPolicy()
    names = [f.name for f in fields(SupervisorPolicy)]
    problems += _unknown(value, names, "supervisor")
    given = {}
    for name in names:
        if name not in value:
            continue
        default = getattr(defaults, name)
        try:
            number = coerce_param(name, value[name], default)
        except ParameterError as exc:
            problems.append(f"supervisor.{name}: {exc}")
            continue
        if not math.isfinite(number) or number < 0 or (name != "max_restarts" and number == 0):
            problems.append(f"supervisor.{name}: {number!r}, expected a positive number")
            continue
        given[name] = number
    policy = replace(defaults, **given)
    if policy.backoff_max_s < policy.backoff_initial_s:
        problems.append("supervisor: backoff_max_s is below backoff_initial_s")
    return policy


def _parse_operator(
    name: Any, entry: Any, path: Path, machines: Mapping[str, Machine], check_modules: bool,
    where_set: dict[tuple[str, str], str], problems: list[str],
) -> OperatorConfig | None:
    where = f"operators.{name}"
    if not isinstance(name, str) or not _NAME.match(name) or name in _RESERVED_NAMES:
        problems.append(f"{where}: operator names are lower-case identifiers, not one of "
                        f"{sorted(_RESERVED_NAMES)}")
        return None
    entry = {} if entry is None else entry
    if not isinstance(entry, dict):
        problems.append(f"{where}: expected a mapping of settings")
        return None
    problems += _unknown(entry, _OPERATOR_KEYS, where)

    module = entry.get("module")
    spec = OPERATORS.get(name)
    if module is None:
        if spec is None:
            problems.append(f"{where}: unknown operator {name!r}; known: {sorted(OPERATORS)} "
                            "(an operator of your own needs module:)")
            return None
        module = f"{OPERATOR_PACKAGE}.{name}"
    elif not isinstance(module, str) or not module:
        problems.append(f"{where}.module: expected a dotted module name or a .py path")
        return None
    elif module.endswith(".py"):
        script = (path.parent / module).resolve()
        if not script.is_file():
            problems.append(f"{where}.module: no file {str(script)!r}")
            return None
        module = str(script)
    elif not re.match(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$", module):
        problems.append(f"{where}.module: {module!r} is not a dotted module name or a .py path")
        return None

    keys = {}
    for kind in ("inputs", "outputs", "queries", "serves"):
        if kind in entry:
            if spec is not None and module == f"{OPERATOR_PACKAGE}.{name}":
                problems.append(f"{where}.{kind}: the keys of operator {name!r} come from "
                                "topnav.dataflow.OPERATORS; only an operator with module: "
                                "declares its own")
            keys[kind] = _key_list(entry[kind], f"{where}.{kind}", problems)
        else:
            keys[kind] = getattr(spec, kind) if spec is not None else ()

    machine = entry.get("machine", DEFAULT_MACHINE)
    if machine not in machines:
        problems.append(f"{where}.machine: unknown machine {machine!r}; "
                        f"machines: {sorted(machines)}")
    restart = _bool(entry.get("restart"), f"{where}.restart", problems, True)
    autostart = _bool(entry.get("autostart"), f"{where}.autostart", problems, True)

    given = entry.get("params") or {}
    if not isinstance(given, dict):
        problems.append(f"{where}.params: expected a mapping of parameter -> value")
        given = {}
    params = dict(given)
    if check_modules:
        loaded = _module_params(module)
        if isinstance(loaded, str):
            problems.append(f"{where}: {loaded}")
        else:
            params = _check_params(name, module, given, *loaded, where, where_set, problems)
    try:
        json.dumps(params)
    except (TypeError, ValueError) as exc:
        problems.append(f"{where}.params: not representable as JSON: {exc}")

    return OperatorConfig(
        name=name, module=module, machine=machine, params=params,
        restart=restart, autostart=autostart,
        terminal=spec.terminal if spec is not None else False, **keys,
    )


def _check_params(
    name: str, module: str, given: Mapping[str, Any], defaults: Mapping[str, Any],
    required: tuple[str, ...], where: str, where_set: dict[tuple[str, str], str],
    problems: list[str],
) -> dict[str, Any]:
    out = {}
    for key, value in given.items():
        at = where_set.get((name, key), f"{where}.params.{key}")
        if key not in defaults:
            problems.append(f"{at}: unknown parameter {key!r} of {module}; "
                            f"known: {sorted(defaults)}")
            continue
        try:
            out[key] = coerce_param(key, value, defaults[key])
        except ParameterError as exc:
            problems.append(f"{at}: {exc}")
    for key in required:
        if given.get(key) is None:
            problems.append(f"{where}.params: missing parameter {key!r} (required by {module})")
    return out


_PARAMS_CACHE: dict[str, tuple[dict[str, Any], tuple[str, ...]]] = {}


def _module_params(module: str) -> tuple[dict[str, Any], tuple[str, ...]] | str:
    """``(PARAMS, REQUIRED)`` of an operator module or script, or the problem as text.

    Successes are cached (a module is imported once); failures are not, so that a
    long-lived process sees a module written or fixed later.
    """
    if module in _PARAMS_CACHE:
        return _PARAMS_CACHE[module]
    try:
        if module.endswith(".py"):
            unique = "_topnav_dataflow_" + re.sub(r"\W", "_", module)
            spec = importlib.util.spec_from_file_location(unique, module)
            if spec is None or spec.loader is None:
                raise ImportError(f"cannot load {module}")
            mod = importlib.util.module_from_spec(spec)
            sys.modules[unique] = mod
            spec.loader.exec_module(mod)
        else:
            mod = importlib.import_module(module)
    except Exception as exc:  # any error while importing is the file's problem to report
        result: Any = f"cannot import module {module}: {type(exc).__name__}: {exc}"
    else:
        params = getattr(mod, "PARAMS", None)
        required = tuple(getattr(mod, "REQUIRED", ()))
        if not isinstance(params, dict):
            result = f"module {module} has no PARAMS dict (parameter name -> default)"
        elif not set(required) <= set(params):
            result = f"module {module}: REQUIRED names {sorted(set(required) - set(params))} " \
                     "that are not in PARAMS"
        else:
            result = _PARAMS_CACHE[module] = (params, required)
    return result


# --------------------------------------------------------------------------- validation


def parse_endpoint(endpoint: str) -> tuple[str, str, int]:
    """``"tcp/127.0.0.1:7447#cfg"`` -> ``("tcp", "127.0.0.1", 7447)``; ValueError if malformed."""
    proto, sep, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    host, colon, port = address.rpartition(":")
    if not sep or proto not in _PROTOCOLS or not colon or not host or not port.isdigit():
        raise ValueError(f"{endpoint!r} is not an endpoint PROTO/HOST:PORT with PROTO one of "
                         f"{list(_PROTOCOLS)}")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    number = int(port)
    if number > 65535:
        raise ValueError(f"{endpoint!r}: port {number} is out of range")
    return proto, host, number


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _has_wildcard(key: str) -> bool:
    return "*" in key or "$" in key


def validate(dataflow: Dataflow) -> None:
    """Check the keys and endpoints of a dataflow; raise :class:`DataflowError` listing problems.

    - every key an operator subscribes to (without wildcards) is published by an
      operator of the file, and every key it queries is served by one;
    - key expressions are valid Zenoh key expressions;
    - endpoints stay on loopback unless their machine says ``remote: true``, and
      then use an encrypted link (tls/quic); listen endpoints use port 0 when a
      machine runs several operators; an operator on another machine than the hub
      needs a hub endpoint it can reach.
    """
    import zenoh  # the reference implementation of key-expression intersection

    problems: list[str] = []
    ops = dataflow.operators
    for op in ops.values():
        for kind in ("inputs", "outputs", "queries", "serves"):
            for key in getattr(op, kind):
                try:
                    zenoh.KeyExpr(dataflow.key(key))
                except Exception:  # zenoh raises its own error type for a bad key
                    problems.append(f"operators.{op.name}.{kind}: {key!r} is not a valid "
                                    "key expression")
    if problems:
        raise DataflowError(dataflow.path, problems)

    def intersects(a: str, b: str) -> bool:
        return zenoh.KeyExpr(dataflow.key(a)).intersects(zenoh.KeyExpr(dataflow.key(b)))

    for op in ops.values():
        optional = OPERATORS[op.name].optional_inputs if op.name in OPERATORS else ()
        for key in op.inputs:
            if _has_wildcard(key) or key in optional:
                continue  # a wildcard subscriber (the recorder) takes whatever there is
            if not any(intersects(key, out) for other in ops.values() for out in other.outputs):
                would = sorted(n for n, s in OPERATORS.items() if key in s.outputs)
                hint = f" (published by {', '.join(would)})" if would else ""
                problems.append(f"operators.{op.name}: subscribes to {key!r} but no operator "
                                f"in the file publishes it{hint}")
        for key in op.queries:
            if not any(intersects(key, s) for other in ops.values() for s in other.serves):
                would = sorted(n for n, s in OPERATORS.items() if key in s.serves)
                hint = f" (served by {', '.join(would)})" if would else ""
                problems.append(f"operators.{op.name}: queries {key!r} but no operator in the "
                                f"file serves it{hint}")

    problems += _check_endpoints(dataflow)
    if problems:
        raise DataflowError(dataflow.path, problems)


def _check_endpoints(df: Dataflow) -> list[str]:
    problems = []
    hub = df.machines[df.hub]
    try:
        proto, host, port = parse_endpoint(df.endpoint)
    except ValueError as exc:
        return [f"zenoh.endpoint: {exc}"]
    if port == 0:
        problems.append(f"zenoh.endpoint: {df.endpoint!r} needs a fixed port (the operators "
                        "connect to it)")
    hub_loopback = _is_loopback(host)
    if not hub_loopback:
        if not hub.remote:
            problems.append(f"zenoh.endpoint: {df.endpoint!r} is not on loopback; only a hub "
                            "machine with remote: true may listen off loopback")
        elif proto not in _SECURE:
            problems.append(f"zenoh.endpoint: {df.endpoint!r} leaves the machine: use tls/ or "
                            "quic/")
    users = {op.machine for op in df.operators.values()}
    for name in sorted(users - {df.hub}):
        if hub_loopback:
            problems.append(f"machines.{name}: runs operators but the hub endpoint "
                            f"{df.endpoint!r} is on loopback of machine {df.hub!r}")
        machine = df.machines[name]
        if machine.remote and name not in df.listen:
            problems.append(f"zenoh.listen.{name}: machine {name!r} is remote: name the "
                            "endpoints its operators listen on (e.g. tls/HOST:0)")
    for name, endpoints in df.listen.items():
        machine = df.machines[name]
        count = sum(op.machine == name for op in df.operators.values())
        for endpoint in endpoints:
            where = f"zenoh.listen.{name}"
            try:
                proto, host, port = parse_endpoint(endpoint)
            except ValueError as exc:
                problems.append(f"{where}: {exc}")
                continue
            if not _is_loopback(host):
                if not machine.remote:
                    problems.append(f"{where}: {endpoint!r} is not on loopback; machine "
                                    f"{name!r} must say remote: true for that")
                elif proto not in _SECURE:
                    problems.append(f"{where}: {endpoint!r} leaves the machine: use tls/ or "
                                    "quic/")
            if port != 0 and count > 1:
                problems.append(f"{where}: {endpoint!r} has a fixed port but {count} operators "
                                "listen there; use port 0")
    return problems + _check_tls(df)


def _secure(endpoint: str) -> bool:
    try:
        return parse_endpoint(endpoint)[0] in _SECURE
    except ValueError:
        return False  # reported by _check_endpoints


def _check_tls(df: Dataflow) -> list[str]:
    """Encrypted links need the CA; a machine that listens on one needs its certificate."""
    listeners = {name for name, endpoints in df.listen.items()
                 if any(_secure(e) for e in endpoints)}
    if _secure(df.endpoint):
        listeners.add(df.hub)
    if not listeners:
        return []
    problems = []
    if df.tls_root_ca is None:
        problems.append("zenoh.tls.root_ca: tls/ and quic/ endpoints need the CA certificate "
                        "that signed the machines' certificates")
    for name in sorted(listeners):
        if df.machines[name].certificate is None:
            problems.append(f"machines.{name}: listens on tls/ or quic/ endpoints; set its "
                            "certificate and private_key (PEM files)")
    return problems


# --------------------------------------------------------------------------- table


def format_table(dataflow: Dataflow, pids: Mapping[str, int | None] | None = None,
                 machine: str | None = None) -> str:
    """Where each operator runs and on which key expressions (``pids``: of those started).

    PID is ``-`` for an operator not started here (another machine, or not selected).
    """
    pids = pids or {}
    rows = [("OPERATOR", "MACHINE", "PID", "INPUTS", "OUTPUTS")]
    for op in dataflow.operators.values():
        pid = pids.get(op.name)
        inputs = [*op.inputs, *(f"{k} (query)" for k in op.queries)]
        outputs = [*op.outputs, *(f"{k} (serve)" for k in op.serves)]
        rows.append((op.name, op.machine, str(pid) if pid else "-",
                     ", ".join(inputs) or "-", ", ".join(outputs) or "-"))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r[:4], widths, strict=True)) + "  " + r[4]
             for r in rows]
    here = f", this is machine {machine}" if machine is not None else ""
    head = (f"hub {dataflow.endpoint} on machine {dataflow.hub}{here}; "
            f"keys under {dataflow.prefix}/")
    return "\n".join([head, *lines])


# --------------------------------------------------------------------------- supervisor


@dataclass(frozen=True)
class SupervisorEvent:
    """One thing the supervisor did or saw (``time`` from time.monotonic)."""

    time: float
    operator: str
    event: str  # started, exited, restarting, gave_up, finished, stopped, killed
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Child:
    config: OperatorConfig
    command: list[str]
    popen: subprocess.Popen | None = None
    state: str = "pending"  # running, backoff, finished, failed, stopped
    starts: int = 0
    restarts: deque[float] = field(default_factory=deque)
    next_start: float = 0.0
    last_exit: int | None = None


class Supervisor:
    """Start the operators of a dataflow on one machine, restart crashes, stop them cleanly.

    ::

        with Supervisor(load_dataflow("dataflow.yaml"), machine="local") as sup:
            sup.run(duration=10.0)      # or: while ...: sup.poll()

    Hosts the hub endpoint (a Zenoh session listening on it) when ``machine`` is
    the dataflow's hub. ``log_dir``: each operator's stdout and stderr go to
    ``log_dir/NAME.log`` instead of the launcher's.
    """

    def __init__(
        self,
        dataflow: Dataflow,
        machine: str = DEFAULT_MACHINE,
        only: Iterable[str] | None = None,
        log_dir: str | Path | None = None,
        env: Mapping[str, str] | None = None,
        host_hub: bool | None = None,
        run_id: str | None = None,
    ) -> None:
        self.dataflow = dataflow
        self.machine = machine
        self.policy = dataflow.supervisor
        selected = dataflow.select(machine, only)
        self._children = {op.name: _Child(op, dataflow.command(op.name)) for op in selected}
        self.host_hub = machine == dataflow.hub if host_hub is None else host_hub
        # The hub's launcher gives its operators a fresh run id (they take only that run's
        # messages); another machine's operators answer whichever run asks them.
        self.run_id = run_id or (uuid.uuid4().hex[:12] if self.host_hub else None)
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self._env = {**os.environ, "PYTHONUNBUFFERED": "1", SUPERVISOR_PID_ENV: str(os.getpid()),
                     **({RUN_ENV: self.run_id} if self.run_id else {}), **(env or {})}
        if not self.run_id:
            self._env.pop(RUN_ENV, None)  # not a run id this launcher inherited
        self._logs: dict[str, Any] = {}
        self._hub: Any = None
        self._lock = threading.RLock()
        self._started = self._stopping = False
        self.events: list[SupervisorEvent] = []

    # ------------------------------------------------------------------ state

    @property
    def names(self) -> list[str]:
        return list(self._children)

    def pid(self, name: str) -> int | None:
        child = self._children[name]
        return child.popen.pid if child.popen is not None and child.state == "running" else None

    def state(self, name: str) -> str:
        return self._children[name].state

    def starts(self, name: str) -> int:
        return self._children[name].starts

    @property
    def hub_session(self) -> Any:
        """The Zenoh session hosting the hub endpoint (``None`` when not the hub or stopped)."""
        return self._hub

    @property
    def failed(self) -> list[str]:
        """Operators the supervisor gave up on."""
        return [n for n, c in self._children.items() if c.state == "failed"]

    @property
    def alive(self) -> bool:
        """Whether any operator is running or waiting to be restarted."""
        return any(c.state in ("running", "backoff", "pending") for c in self._children.values())

    def table(self) -> str:
        run = (f"run {self.run_id}: its operators take only this run's messages" if self.run_id
               else "no run id: these operators answer whichever run asks them")
        return format_table(self.dataflow, {n: self.pid(n) for n in self._children},
                            machine=self.machine) + "\n" + run

    def _event(self, name: str, event: str, **detail: Any) -> None:
        self.events.append(SupervisorEvent(time.monotonic(), name, event, detail))

    # ------------------------------------------------------------------ life cycle

    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Host the hub (if this machine is the hub) and start every selected operator."""
        with self._lock:
            if self._started:
                raise SupervisorError("supervisor already started")
            self._started = True
            if self.host_hub:
                from topnav.bus import open_session

                try:
                    self._hub = open_session(connect=[], listen=[self.dataflow.endpoint],
                                             tls=self.dataflow.tls_for(self.machine))
                except Exception as exc:  # zenoh reports a busy port as its own error type
                    why = ("is in use (another topnav run?); give this run another one "
                           "with --endpoint tcp/127.0.0.1:PORT" if "in use" in str(exc)
                           else f"cannot be listened on: {str(exc).splitlines()[0]}")
                    raise SupervisorError(f"hub endpoint {self.dataflow.endpoint} {why}") from None
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
            for child in self._children.values():
                self._spawn(child)

    def _spawn(self, child: _Child) -> None:
        name = child.config.name
        out: Any = None
        if self.log_dir is not None:
            out = self._logs.get(name)
            if out is None:
                out = self._logs[name] = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115
        try:
            child.popen = subprocess.Popen(
                child.command,
                stdin=None if child.config.terminal else subprocess.DEVNULL,
                stdout=out, stderr=subprocess.STDOUT if out is not None else None,
                env=self._env,
                # Own session: a terminal's Ctrl-C reaches the supervisor only, which
                # then stops the operators in order.
                start_new_session=True,
            )
        except OSError as exc:
            child.state = "failed"
            log.error("cannot start %s: %s", name, exc)
            self._event(name, "gave_up", reason=f"cannot start: {exc}")
            return
        child.state = "running"
        child.starts += 1
        self._event(name, "started", pid=child.popen.pid, attempt=child.starts)
        log.info("started %s (pid %d) on %s", name, child.popen.pid, self.machine)

    def poll(self) -> None:
        """Notice exited operators; schedule and perform restarts with back-off."""
        with self._lock:
            if self._stopping or not self._started:
                return
            now = time.monotonic()
            for name, child in self._children.items():
                if child.state == "running" and child.popen.poll() is not None:
                    self._exited(name, child, now)
                if child.state == "backoff" and now >= child.next_start:
                    child.restarts.append(now)
                    self._spawn(child)

    def _exited(self, name: str, child: _Child, now: float) -> None:
        code = child.popen.returncode
        child.last_exit = code
        self._event(name, "exited", code=code)
        if code == 0:
            child.state = "finished"
            log.info("%s finished", name)
            self._event(name, "finished")
            return
        if not child.config.restart:
            child.state = "failed"
            log.error("%s exited with %s; restart is off", name, code)
            self._event(name, "gave_up", reason=f"exit {code}, restart off")
            return
        while child.restarts and now - child.restarts[0] > self.policy.restart_window_s:
            child.restarts.popleft()
        recent = len(child.restarts)
        if recent >= self.policy.max_restarts:
            child.state = "failed"
            log.error("%s exited with %s; giving up after %d restarts in %.0f s", name, code,
                      recent, self.policy.restart_window_s)
            self._event(name, "gave_up", reason=f"{recent} restarts in "
                        f"{self.policy.restart_window_s} s")
            return
        delay = self.policy.backoff(recent)
        child.state = "backoff"
        child.next_start = now + delay
        log.warning("%s exited with %s; restarting in %.2f s", name, code, delay)
        self._event(name, "restarting", delay_s=delay, code=code)

    def run(self, duration: float | None = None, stop: threading.Event | None = None,
            interval: float = 0.05) -> int:
        """Supervise until ``stop`` is set, ``duration`` passes or nothing is left to run.

        Starts the operators if needed and stops them at the end. Returns 1 if the
        supervisor gave up on an operator, else 0.
        """
        if not self._started:
            self.start()
        stop = stop or threading.Event()
        deadline = None if duration is None else time.monotonic() + duration
        try:
            while self.alive:
                self.poll()
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                if stop.wait(interval if left is None else min(interval, left)):
                    break
        finally:
            self.stop()
        return 1 if self.failed else 0

    def stop(self) -> None:
        """SIGINT every running operator, wait; SIGTERM, wait; SIGKILL. Close the hub."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
            running = [n for n, c in self._children.items() if c.state == "running"]
            if running:
                log.info("stopping %s", ", ".join(running))
            for child in self._children.values():
                if child.state in ("backoff", "pending"):
                    child.state = "stopped"
            steps = ((signal.SIGINT, self.policy.stop_timeout_s),
                     (signal.SIGTERM, self.policy.term_timeout_s),
                     (signal.SIGKILL, 5.0))
            for sig, timeout in steps:
                running = [c for c in self._children.values()
                           if c.state == "running" and c.popen.poll() is None]
                if not running:
                    break
                for child in running:
                    if sig == signal.SIGKILL:
                        log.warning("%s did not stop: killing it", child.config.name)
                        self._event(child.config.name, "killed")
                    _signal_group(child.popen, sig)
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline and any(
                        c.popen.poll() is None for c in running):
                    time.sleep(0.02)
            for name, child in self._children.items():
                if child.state == "running":
                    child.last_exit = child.popen.wait(timeout=5.0)
                    child.state = "stopped"
                    self._event(name, "stopped", code=child.last_exit)
            for out in self._logs.values():
                out.close()
            self._logs.clear()
            if self._hub is not None:
                self._hub.close()
                self._hub = None


def _signal_group(popen: subprocess.Popen, sig: int) -> None:
    """Send ``sig`` to the operator's process group (its own session), if still there."""
    try:
        os.killpg(popen.pid, sig)
    except ProcessLookupError:
        pass
    except PermissionError:
        popen.send_signal(sig)
