"""The supervisor: starts a machine's operators, restarts crashes, stops them in order;
and the table of what runs where."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
import uuid
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from topnav.transport.dataflow.config import (
    DEFAULT_MACHINE,
    Dataflow,
    OperatorConfig,
    SupervisorError,
)
from topnav.transport.runtime import (
    RUN_ENV,
    SETUP_EXIT,
    STARTED_ENV,
    SUPERVISOR_PID_ENV,
)

log = logging.getLogger("topnav.dataflow")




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
                     STARTED_ENV: repr(time.time()),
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
                from topnav.transport.bus import open_session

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

    def _last_line(self, name: str) -> str:
        """The last line ``name`` wrote to its log ("" without a log folder)."""
        if self.log_dir is None or not (self.log_dir / f"{name}.log").is_file():
            return ""
        with open(self.log_dir / f"{name}.log", "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            lines = f.read().decode("utf-8", "replace").strip().splitlines()
        return lines[-1] if lines else ""

    def gave_up_on(self) -> dict[str, str]:
        """Why each operator the supervisor gave up on was given up on."""
        return {e.operator: str(e.detail.get("reason", "")) for e in self.events
                if e.event == "gave_up"}

    def _exited(self, name: str, child: _Child, now: float) -> None:
        code = child.popen.returncode
        child.last_exit = code
        self._event(name, "exited", code=code)
        if code == 0:
            child.state = "finished"
            log.info("%s finished", name)
            self._event(name, "finished")
            return
        if code == SETUP_EXIT:
            child.state = "failed"
            why = self._last_line(name) or "it cannot start as configured"
            log.error("%s cannot start: %s", name, why)
            self._event(name, "gave_up", reason=why)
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
