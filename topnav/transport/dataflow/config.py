"""A loaded dataflow as data: machines, the supervisor's policy, operators, the flow."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from topnav.transport.bus import TlsFiles, prefix_for

DEFAULT_MACHINE = "local"
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)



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
    tls_mutual: bool = False  # each peer must show a certificate the CA signed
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

    def listen_for(self, machine: str) -> tuple[str, ...]:
        return self.listen.get(machine, DEFAULT_LISTEN)

    def tls_for(self, machine: str) -> TlsFiles | None:
        """The TLS files of sessions on ``machine`` (None: the file sets no ``zenoh.tls``)."""
        if self.tls_root_ca is None:
            return None
        m = self.machines[machine]
        return TlsFiles(self.tls_root_ca, m.certificate, m.private_key, mutual=self.tls_mutual)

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
            if tls.mutual:
                cmd += ["--tls-mutual"]
        return cmd
