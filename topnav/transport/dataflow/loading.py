"""Reading a dataflow file: YAML, overrides, and the checks of every entry."""

from __future__ import annotations

import copy
import importlib
import importlib.util
import json
import math
import re
import sys
from collections.abc import Iterable, Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import yaml

from topnav.transport.bus import DEFAULT_ROBOT, prefix_for
from topnav.transport.dataflow.config import (
    DEFAULT_MACHINE,
    Dataflow,
    DataflowError,
    Machine,
    OperatorConfig,
    SupervisorPolicy,
)
from topnav.transport.dataflow.network import is_loopback, validate
from topnav.transport.dataflow.table import OPERATOR_PACKAGE, OPERATORS
from topnav.transport.runtime import (
    ParameterError,
    coerce_param,
    parse_set,
    resolve_params,
)

VERSION = 1



_RESERVED_NAMES = {"robot", "zenoh", "supervisor", "version", "machines", "operators"}
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_TOP_KEYS = ("version", "robot", "zenoh", "machines", "supervisor", "operators")
_ZENOH_KEYS = ("endpoint", "hub", "listen", "tls")
_TLS_KEYS = ("root_ca", "mutual")
_MACHINE_KEYS = ("host", "remote", "certificate", "private_key")
_OPERATOR_KEYS = ("machine", "module", "params", "restart", "autostart",
                  "inputs", "outputs", "queries", "serves")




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


def with_overrides(flow: Dataflow, overrides: Mapping[str, Any] | Iterable[str]) -> Dataflow:
    """A copy of ``flow`` with ``OP.PARAM``, ``robot``, ``zenoh.KEY`` or ``supervisor.KEY``
    set (a mapping, or ``--set`` texts ``"key=value"``), checked as the file is."""
    raw, where = _apply_overrides(flow.raw, flow.overridden, overrides, flow.path)
    return _build(raw, flow.path, flow.check_modules, where)


def with_params(flow: Dataflow, **by_operator: Mapping[str, Any]) -> Dataflow:
    """A copy of ``flow`` with parameters set per operator.

    ``with_params(df, camera={"scene": "castle"}, map={"path": "memories/x"})``
    """
    return with_overrides(flow, {
        f"{op}.{name}": value
        for op, values in by_operator.items() for name, value in values.items()
    })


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
    tls_root_ca, tls_mutual = _parse_tls(zenoh.get("tls"), path, problems)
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
        machines=machines, operators=operators, tls_root_ca=tls_root_ca,
        tls_mutual=tls_mutual, supervisor=policy,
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


def _parse_tls(value: Any, path: Path, problems: list[str]) -> tuple[str | None, bool]:
    """``zenoh.tls``: the CA file, and whether links are mutual (each peer shows its
    certificate)."""
    if value is None:
        return None, False
    if not isinstance(value, dict):
        problems.append("zenoh.tls: expected a mapping {root_ca: PEM file, mutual: bool}")
        return None, False
    problems += _unknown(value, _TLS_KEYS, "zenoh.tls")
    if "root_ca" not in value:
        problems.append("zenoh.tls.root_ca: required (the CA that signed the machines' "
                        "certificates)")
    mutual = value.get("mutual", False)
    if not isinstance(mutual, bool):
        problems.append(f"zenoh.tls.mutual: {mutual!r}: expected true or false")
        mutual = False
    return _pem_file(value.get("root_ca"), path, "zenoh.tls.root_ca", problems), mutual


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
        if not remote and not is_loopback(host):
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
                                "topnav.transport.dataflow.OPERATORS; only an operator with "
                                "module: declares its own")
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


def operator_params(name: str, given: Mapping[str, Any]) -> dict[str, Any]:
    """The built-in operator ``name``'s parameters as it runs them: its defaults (``PARAMS``)
    with ``given`` over them (what a dataflow file or a recording names: only what it set);
    DataflowError when its module cannot be read, ParameterError for a name it does not take."""
    loaded = _module_params(f"{OPERATOR_PACKAGE}.{name}")
    if isinstance(loaded, str):
        raise DataflowError(f"{OPERATOR_PACKAGE}.{name}", [loaded])
    return resolve_params(name, loaded[0], given)
