"""What every operator process shares: arguments, parameters, session, clean shutdown.

An operator is started as ``python -m topnav.operators.NAME --endpoint E --prefix P
--params JSON [--set key=value ...]`` (``topnav run`` does this from dataflow.yaml).
Its module declares its parameters and their defaults, then loops::

    PARAMS = {"eps_distance": EPS_DISTANCE_M, "backend": "sift"}

    def main(argv=None):
        with operator_context("watchdog", PARAMS, argv) as ctx:
            frames = Inbox(ctx.session, ctx.key(FRAME_KEY), "topnav.RGBD")
            ...
            while not ctx.stop.is_set(): ...
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from topnav.transport.bus import (
    COMMAND_KEY,
    DEFAULT_ENDPOINT,
    DROP_LOG_INTERVAL_S,
    Inbox,
    TlsFiles,
    declare_publisher,
    encode,
    open_session,
    prefix_for,
)

log = logging.getLogger("topnav.runtime")


# The supervisor's pid, set in each operator's environment: an operator ends with it.
SUPERVISOR_PID_ENV = "TOPNAV_SUPERVISOR_PID"
# An operator that cannot start as configured (a model that does not load, a parameter that
# names nothing) exits with this status after one line on stderr: the supervisor does not
# restart it, since a restart would meet the same problem (sysexits' EX_CONFIG).
SETUP_EXIT = 78


class SetupError(RuntimeError):
    """Raised inside an operator's context: one line on stderr, exit :data:`SETUP_EXIT`."""


# The run id the hub's supervisor gives the operators it starts: they stamp what they publish
# with it and take only messages of that run (topnav.transport.bus.Inbox).
RUN_ENV = "TOPNAV_RUN"
# When the run began (Unix seconds): a restarted operator names its files as its first start did.
STARTED_ENV = "TOPNAV_STARTED"
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _run_started() -> float:
    try:
        return float(os.environ[STARTED_ENV])
    except (KeyError, ValueError):
        return time.time()


def set_on_signals(stop: threading.Event) -> threading.Event:
    """Have SIGINT and SIGTERM set ``stop``; returns it.

    The handler runs in the main thread between two bytecodes, possibly while that thread
    holds ``stop``'s own lock inside ``stop.wait()``: an ``Event.set`` there would wait for
    that lock forever (an orphaned operator hung so, SIGTERMed by its supervisor's death). So
    the handler hands the set to a thread of its own.
    """
    def handler(*_: Any) -> None:
        threading.Thread(target=stop.set, daemon=True).start()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return stop


def end_with_supervisor() -> None:
    """Have Linux send this operator SIGTERM when its supervisor dies, however it dies.

    Each operator runs in its own session (so that a terminal's Ctrl-C reaches only the
    supervisor), so without this a SIGKILLed `topnav run` would leave its operators running,
    and a second run would have two of each on one prefix.
    """
    parent = os.environ.pop(SUPERVISOR_PID_ENV, None)  # not for processes this one starts
    if not parent or not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        log.warning("prctl(PR_SET_PDEATHSIG) failed (errno %d): this operator may outlive "
                    "its supervisor", ctypes.get_errno())
        return
    if os.getppid() != int(parent):  # the supervisor died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)


class ParameterError(ValueError):
    """An operator parameter that is unknown or of the wrong type."""


def coerce_param(name: str, value: Any, default: Any) -> Any:
    """``value`` converted to the type of ``default`` (strings from ``--set`` included)."""
    if default is None or value is None:
        return value
    kind = type(default)
    try:
        if kind is bool:
            if isinstance(value, str):
                low = value.strip().lower()
                if low not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError(value)
                return low in ("true", "1", "yes")
            return bool(value)
        if kind in (list, tuple, dict) and isinstance(value, str):
            value = json.loads(value)
        if kind in (int, float) and isinstance(value, bool):
            raise ValueError(value)
        return kind(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(
            f"parameter {name!r}: {value!r} is not a valid {kind.__name__}"
        ) from exc


def resolve_params(
    operator: str, defaults: Mapping[str, Any], given: Mapping[str, Any]
) -> dict[str, Any]:
    """Defaults overridden by ``given``; unknown names are an error that lists the known ones."""
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise ParameterError(
            f"operator {operator!r}: unknown parameter(s) {unknown}; known: {sorted(defaults)}"
        )
    out = dict(defaults)
    for name, value in given.items():
        out[name] = coerce_param(name, value, defaults[name])
    return out


def parse_set(items: list[str]) -> dict[str, str]:
    """``["a=1", "b=x"]`` -> ``{"a": "1", "b": "x"}``."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ParameterError(f"--set {item!r}: expected key=value")
        out[name.strip()] = value
    return out


@dataclass
class OperatorContext:
    """One running operator: its Zenoh session, key prefix, parameters and stop flag."""

    name: str
    session: Any
    prefix: str
    params: dict[str, Any]
    run: str = ""  # the launcher's run id ("" when started by hand: any run is taken)
    started: float = field(default_factory=time.time)  # when the run began (Unix seconds)
    stop: threading.Event = field(default_factory=threading.Event)
    _publishers: dict[str, Any] = field(default_factory=dict)
    _inboxes: list[Inbox] = field(default_factory=list)
    _complaints: dict[str, list[float]] = field(default_factory=dict)  # kind: [count, logged at]

    def key(self, name: str) -> str:
        return f"{self.prefix}/{name}"

    def inbox(self, name: str, kind: str, **options: Any) -> Inbox:
        """Subscribe to ``prefix/name`` (see :class:`topnav.transport.bus.Inbox`), this run's
        messages only; counted in stats."""
        inbox = Inbox(self.session, self.key(name), kind, run=self.run or None, **options)
        self._inboxes.append(inbox)
        return inbox

    def each(self, inbox: Inbox, poll_s: float = 0.2) -> Iterator[dict[str, Any]]:
        """The newest message of ``inbox`` whenever one with another ``seq`` arrives, until
        stopped.

        Skipping to the newest keeps a slow operator on the live frame instead of a queue
        of stale ones; repeats of a ``seq`` (heartbeats) are not yielded again, and a stray
        far-off ``seq`` is answered once without hiding the frames after it.
        """
        done = None
        while not self.stop.is_set():
            msg = inbox.wait_new(done, timeout=poll_s, stop=self.stop)
            if msg is not None:
                done = msg["seq"]
                yield msg

    def complain(self, kind: str, text: str) -> None:
        """Log a warning about a request that cannot be served, at most once per
        ``DROP_LOG_INTERVAL_S`` per ``kind`` (with how many came since): a flood of such
        requests must not flood the log, nor block on a full pipe."""
        entry = self._complaints.setdefault(kind, [0, -math.inf])
        entry[0] += 1
        now = time.monotonic()
        if now - entry[1] >= DROP_LOG_INTERVAL_S:
            more = f" ({int(entry[0]) - 1} more since the last such line)" if entry[0] > 1 else ""
            log.warning("%s%s", text, more)
            entry[:] = [0, now]

    def stats(self) -> dict[str, dict[str, int]]:
        """Messages received, dropped (malformed) and foreign (another run's) per key."""
        return {i.key: {"received": i.received, "dropped": i.dropped, "foreign": i.foreign}
                for i in self._inboxes}

    def ready(self) -> None:
        """Announce that the subscriptions are declared (a liveliness token) and serve
        ``prefix/stats/<name>``: the :meth:`stats` as JSON, for tools and tests."""
        self._publishers["@alive"] = self.session.liveliness().declare_token(
            alive_key(self.prefix, self.name))

        def on_query(query: Any) -> None:
            query.reply(query.key_expr, json.dumps(self.stats()).encode())

        self._publishers["@stats"] = self.session.declare_queryable(
            self.key(f"stats/{self.name}"), on_query)

    def publish_payload(self, name: str, payload: bytes) -> None:
        """Publish an encoded message again on ``prefix/name`` (an answer asked for twice)."""
        pub = self._publishers.get(name)
        if pub is None:
            pub = self._publishers[name] = declare_publisher(self.session, self.key(name))
        pub.put(payload)

    def publish(self, name: str, kind: str, seq: int, answers: dict[str, Any] | None = None,
                **fields: Any) -> bytes:
        """Encode and publish one message on ``prefix/name``; returns the payload. It carries
        this run's id, or, ``answers`` given (the message it responds to), that message's:
        an operator on another machine answers the run it is asked by."""
        pub = self._publishers.get(name)
        if pub is None:
            pub = self._publishers[name] = declare_publisher(self.session, self.key(name))
        run = answers.get("run") if answers is not None and not self.run else self.run
        payload = encode(kind, seq=seq, run=run or None, **fields)
        pub.put(payload)
        return payload


class LockStep:
    """A frame source's side of the lock-step protocol (the camera, the ROS 2 bridge, a
    recording's camera): ``cmd/action`` commands, each answering the frame whose ``seq`` it
    carries; any other is stale and dropped. Make it before ``ctx.ready()`` (it subscribes);
    tell it each frame published (:meth:`published`)."""

    def __init__(self, ctx: OperatorContext) -> None:
        self._ctx = ctx
        self._commands: queue.Queue = queue.Queue()
        ctx.inbox(COMMAND_KEY, "topnav.Command", on_message=self._commands.put)
        self.seq: int | None = None
        self._resend: Callable[[], None] = lambda: None
        self._since = time.monotonic()

    def published(self, seq: int, resend: Callable[[], None]) -> None:
        """Frame ``seq`` is the current one, just published (again, when a resend);
        ``resend`` publishes it again."""
        if seq != self.seq:
            self._since = time.monotonic()
        self.seq, self._resend = seq, resend

    def commands(self, heartbeat_s: float, resend_for_s: float = math.inf
                 ) -> Iterator[dict[str, Any]]:
        """Each command answering the current frame, until stopped. While none comes, the
        frame is re-sent every ``heartbeat_s`` (late subscribers, a restarted planner get it)
        for at most ``resend_for_s`` after it was first published: a run whose planner has
        ended is left silent, and its recording stops growing."""
        while not self._ctx.stop.is_set():
            try:
                cmd = self._commands.get(timeout=heartbeat_s)
            except queue.Empty:
                if time.monotonic() - self._since < resend_for_s:
                    self._resend()
                continue
            if cmd["seq"] == self.seq:
                yield cmd


def alive_key(prefix: str, name: str) -> str:
    return f"{prefix}/alive/{name}"


def live_operators(session: Any, prefix: str, wait_s: float = 2.0) -> list[str]:
    """The operators alive on ``prefix`` (liveliness tokens), asked for up to ``wait_s``: a
    session just opened may not have reached every peer yet."""
    deadline = time.monotonic() + wait_s
    while True:
        alive = sorted(_alive_names(session, prefix))
        if alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.2)


def _alive_names(session: Any, prefix: str) -> set[str]:
    """The operator names with a liveliness token under ``prefix`` now."""
    return {str(reply.ok.key_expr).rsplit("/", 1)[-1]
            for reply in session.liveliness().get(alive_key(prefix, "*"), timeout=1.0)
            if reply.ok is not None}


def wait_alive(session: Any, prefix: str, names: list[str], timeout: float) -> list[str]:
    """Wait until operators ``names`` announced :meth:`OperatorContext.ready`; the missing ones."""
    deadline = time.monotonic() + timeout
    missing = list(names)
    while missing:
        alive = _alive_names(session, prefix)
        missing = [n for n in names if n not in alive]
        if not missing or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    return missing


def operator_parser(name: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"topnav.operators.{name}")
    parser.add_argument("--endpoint", action="append", default=None,
                        help=f"Zenoh endpoint to connect to (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--listen", action="append", default=None,
                        help="endpoint this operator listens on (default tcp/127.0.0.1:0)")
    parser.add_argument("--prefix", default=prefix_for(), help="key-expression prefix")
    parser.add_argument("--params", default="{}", help="parameters as a JSON object")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one parameter (repeatable)")
    parser.add_argument("--tls-root-ca", default=None,
                        help="CA certificate (PEM) of tls/ and quic/ links")
    parser.add_argument("--tls-certificate", default=None,
                        help="this machine's certificate (PEM), for tls/ listen endpoints")
    parser.add_argument("--tls-private-key", default=None, help="its private key (PEM)")
    parser.add_argument("--tls-mutual", action="store_true",
                        help="show this certificate when connecting; peers without one are "
                             "refused")
    parser.add_argument("--log-level", default="INFO")
    return parser


@contextmanager
def operator_context(
    name: str, defaults: Mapping[str, Any], argv: list[str] | None = None
) -> Iterator[OperatorContext]:
    """Parse an operator's command line, open its session, stop cleanly on SIGINT/SIGTERM."""
    args = operator_parser(name).parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    try:
        given = json.loads(args.params)
    except json.JSONDecodeError as exc:
        raise ParameterError(f"operator {name!r}: --params is not JSON: {exc}") from exc
    if not isinstance(given, dict):
        raise ParameterError(f"operator {name!r}: --params must be a JSON object")
    given.update(parse_set(args.set))
    params = resolve_params(name, defaults, given)
    session = open_session(
        connect=args.endpoint or [DEFAULT_ENDPOINT],
        listen=args.listen or ["tcp/127.0.0.1:0"],
        tls=None if args.tls_root_ca is None else TlsFiles(
            args.tls_root_ca, args.tls_certificate, args.tls_private_key, args.tls_mutual),
    )
    ctx = OperatorContext(name=name, session=session, prefix=args.prefix, params=params,
                          run=os.environ.get(RUN_ENV, ""), started=_run_started())
    if threading.current_thread() is threading.main_thread():
        set_on_signals(ctx.stop)
        end_with_supervisor()
    log.info("operator %s on %s, params %s", name, args.prefix, params)
    try:
        yield ctx
    except SetupError as exc:
        print(str(exc), file=sys.stderr, flush=True)
        raise SystemExit(SETUP_EXIT) from None
    finally:
        # Let samples still queued leave before the links close.
        time.sleep(0.2)
        for inbox in ctx._inboxes:
            inbox.close()
        session.close()


class Requests:
    """Keyframe requests (``topnav.Keyframe``) to serve, for an operator that answers them.

    The planner asks once per frame, so a backlog is a flood or a stray sender: only the newest
    ``max_pending`` are kept (``on_overflow(max_pending)`` is called when one is dropped). A
    stale planner asks again: a request pending or being answered is not queued twice, and
    one answered already (of the last ``remember``) gets its answer again, since the asker
    may have missed it (a restarted policy).
    """

    def __init__(self, max_pending: int, on_overflow: Any = None, remember: int = 64) -> None:
        self._pending: deque = deque(maxlen=max_pending)
        self._answers: OrderedDict[tuple, tuple[str, bytes]] = OrderedDict()
        self._busy: tuple | None = None
        self._remember = remember
        self._on_overflow = on_overflow
        self._cond = threading.Condition()

    @staticmethod
    def identity(req: dict[str, Any]) -> tuple:
        return req["seq"], req["memory"], req["keyframe"], tuple(req["candidates"] or ())

    def add(self, req: dict[str, Any]) -> None:
        """Queue ``req`` (from Zenoh's thread) unless it is pending or being answered."""
        ident = self.identity(req)
        with self._cond:
            if ident == self._busy or any(self.identity(r) == ident for r in self._pending):
                return
            if len(self._pending) == self._pending.maxlen and self._on_overflow is not None:
                self._on_overflow(self._pending.maxlen)
            self._pending.append(req)
            self._cond.notify()

    def next(self, wait_s: float = 0.2) -> tuple[dict[str, Any] | None, bool]:
        """The oldest pending request (now being answered) and whether more wait."""
        with self._cond:
            self._busy = None
            if not self._pending:
                self._cond.wait(wait_s)
            if not self._pending:
                return None, False
            req = self._pending.popleft()
            self._busy = self.identity(req)
            return req, bool(self._pending)

    def answer_of(self, req: dict[str, Any]) -> tuple[str, bytes] | None:
        """(key, payload) of the answer ``req`` got already, or None."""
        return self._answers.get(self.identity(req))

    def answered(self, req: dict[str, Any], key: str, payload: bytes) -> None:
        self._answers[self.identity(req)] = (key, payload)
        while len(self._answers) > self._remember:
            self._answers.popitem(last=False)
