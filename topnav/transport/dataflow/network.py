"""Endpoint and TLS rules of a dataflow: loopback unless a machine is remote, secure links
between machines."""

from __future__ import annotations

import ipaddress
import re

from topnav.transport.dataflow.config import Dataflow, DataflowError
from topnav.transport.dataflow.table import OPERATORS

_PROTOCOLS = ("tcp", "tls", "quic")
_SECURE = ("tls", "quic")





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


def is_loopback(host: str) -> bool:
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
    hub_loopback = is_loopback(host)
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
            if not is_loopback(host):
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
    """Encrypted links need the CA; a machine that listens on one needs its certificate, and
    with mutual TLS every machine that runs operators does (it shows it when connecting)."""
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
    if df.tls_mutual:
        users = {op.machine for op in df.operators.values()} | {df.hub}
        for name in sorted(users - listeners):
            if df.machines[name].certificate is None:
                problems.append(f"machines.{name}: zenoh.tls.mutual: every machine shows a "
                                "certificate; set its certificate and private_key (PEM files)")
    return problems
