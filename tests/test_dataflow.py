"""dataflow.yaml parsing and validation, the Supervisor and `topnav run` (real processes, Zenoh)."""

from __future__ import annotations

import copy
import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from conftest import free_port, project_flow

from topnav.transport.bus import SCHEMA_BY_KEY, decode, open_session
from topnav.transport.dataflow import (
    OPERATORS,
    DataflowError,
    Supervisor,
    SupervisorError,
    SupervisorPolicy,
    load_dataflow,
    parse_endpoint,
    with_overrides,
    with_params,
)

ROOT = Path(__file__).resolve().parents[1]
TICKER = Path(__file__).resolve().parent / "fake_operators" / "ticker.py"




def ticker_flow(port: int, marker: Path, **ticker_params) -> dict:
    params = {"label": "t", "marker": str(marker), **ticker_params}
    return {
        "version": 1,
        "robot": f"test{port}",
        "zenoh": {"endpoint": f"tcp/127.0.0.1:{port}"},
        "supervisor": {"backoff_initial_s": 0.1, "backoff_max_s": 0.2, "max_restarts": 3,
                       "restart_window_s": 60.0, "stop_timeout_s": 3.0, "term_timeout_s": 1.0},
        "operators": {"ticker": {"module": str(TICKER), "outputs": ["test/tick"],
                                 "params": params}},
    }


def write(tmp_path: Path, flow: dict, name: str = "flow.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(flow, sort_keys=False))
    return path


def marker_lines(marker: Path) -> list[tuple[str, int, float]]:
    if not marker.exists():
        return []
    out = []
    for line in marker.read_text().splitlines():
        event, pid, stamp = line.split()
        out.append((event, int(pid), float(stamp)))
    return out


def wait_until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


# --------------------------------------------------------------------------- parsing


def test_load_defaults_overrides_and_command(tmp_path):
    path = write(tmp_path, ticker_flow(7447, tmp_path / "m"))
    df = load_dataflow(path, ["ticker.period_s=0.5", "robot=alpha"])
    assert df.prefix == "topnav/alpha" and df.hub == "local" and df.endpoint.endswith(":7447")
    op = df.operators["ticker"]
    assert op.params["period_s"] == 0.5 and isinstance(op.params["period_s"], float)
    assert op.module == str(TICKER) and op.machine == "local" and op.outputs == ("test/tick",)
    assert df.supervisor == SupervisorPolicy(0.1, 0.2, 3, 60.0, 3.0, 1.0)
    cmd = df.command("ticker")
    assert cmd[:2] == [sys.executable, str(TICKER)]
    assert cmd[cmd.index("--prefix") + 1] == "topnav/alpha"
    assert cmd[cmd.index("--listen") + 1] == "tcp/127.0.0.1:0"

    again = with_params(df, ticker={"exit_code": "7"})
    assert again.operators["ticker"].params["exit_code"] == 7
    assert again.operators["ticker"].params["period_s"] == 0.5  # earlier overrides kept
    assert df.operators["ticker"].params.get("exit_code") is None  # the original is unchanged
    assert with_overrides(df, {"zenoh.endpoint": "tcp/127.0.0.1:9000"}).endpoint.endswith("9000")
    assert [o.name for o in df.select("local", None)] == ["ticker"]


def test_backoff_policy_doubles_and_caps():
    policy = SupervisorPolicy(backoff_initial_s=0.5, backoff_max_s=10.0)
    assert [policy.backoff(k) for k in range(7)] == [0.5, 1, 2, 4, 8, 10, 10]


def test_parse_endpoint():
    assert parse_endpoint("tcp/127.0.0.1:7447") == ("tcp", "127.0.0.1", 7447)
    assert parse_endpoint("tls/[::1]:7447#root_ca_certificate_file=ca.pem") == ("tls", "::1", 7447)
    for bad in ("127.0.0.1:7447", "udpx/1.2.3.4:1", "tcp/127.0.0.1", "tcp/127.0.0.1:99999"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


def _camera_only(flow):
    # A known operator with a stand-in module: its keys come from the OPERATORS table.
    flow["operators"] = {"camera": {"module": str(TICKER), "params": {"label": "c"}}}


def _registration_without_map(flow):
    flow["operators"] = {
        "registration": {"module": str(TICKER), "params": {"label": "r"}},
        "camera": {"module": str(TICKER), "params": {"label": "c"}},
        "teleop": {"module": str(TICKER), "params": {"label": "k"}},
        "feeder": {"module": str(TICKER), "outputs": ["planner/keyframe"],
                   "params": {"label": "f"}},
    }


PEMS = ("ca.pem", "robot.pem", "robot.key", "hub.pem", "hub.key")


def _remote(flow, proto="tls", listen=True):
    # PEM paths are relative to the dataflow file; tests that load it write them (_pems).
    flow["machines"] = {"local": {"host": "127.0.0.1"},
                        "robot": {"host": "192.168.7.2", "remote": True,
                                  "certificate": "robot.pem", "private_key": "robot.key"}}
    flow["zenoh"] = {"endpoint": f"{proto}/192.168.7.1:7447", "hub": "hub",
                     "tls": {"root_ca": "ca.pem"},
                     **({"listen": {"robot": ["tls/192.168.7.2:0"]}} if listen else {})}
    flow["machines"]["hub"] = {"host": "192.168.7.1", "remote": True,
                               "certificate": "hub.pem", "private_key": "hub.key"}
    flow["operators"]["ticker"]["machine"] = "robot"


def _pems(folder: Path) -> None:
    for name in PEMS:
        (folder / name).write_text("-----BEGIN CERTIFICATE-----\n")


ERRORS = {
    "version": (lambda f: f.update(version=2), "version: 2, expected 1"),
    "top-level key": (lambda f: f.update(operatorz={}), "top level: unknown key 'operatorz'"),
    "unknown operator": (lambda f: f["operators"].update(camra={}), "unknown operator 'camra'"),
    "operator key": (lambda f: f["operators"]["ticker"].update(modul="x"),
                     "operators.ticker: unknown key 'modul'"),
    "unknown machine": (lambda f: f["operators"]["ticker"].update(machine="robot"),
                        "operators.ticker.machine: unknown machine 'robot'"),
    "unknown parameter": (lambda f: f["operators"]["ticker"]["params"].update(sped=1),
                          "operators.ticker.params.sped: unknown parameter 'sped'"),
    "missing parameter": (lambda f: f["operators"]["ticker"]["params"].pop("label"),
                          "operators.ticker.params: missing parameter 'label'"),
    "parameter type": (lambda f: f["operators"]["ticker"]["params"].update(period_s="fast"),
                       "'fast' is not a valid float"),
    "no module file": (lambda f: f["operators"]["ticker"].update(module="nope/x.py"),
                       "operators.ticker.module: no file"),
    "module import": (lambda f: f["operators"]["ticker"].update(module="topnav.no_such_mod"),
                      "cannot import module topnav.no_such_mod"),
    "nothing publishes": (_camera_only, "operators.camera: subscribes to 'cmd/action' but no "
                                        "operator in the file publishes it (published by "),
    "custom input": (lambda f: f["operators"]["ticker"].update(inputs=["test/nobody"]),
                     "subscribes to 'test/nobody' but no operator"),
    "not served": (_registration_without_map, "queries 'map/**' but no operator in the "
                                                  "file serves it (served by map)"),
    "table keys": (lambda f: f["operators"].update(watchdog={"inputs": ["x"]}),
                   "the keys of operator 'watchdog' come from topnav.transport.dataflow.OPERATORS"),
    "bad key": (lambda f: f["operators"]["ticker"].update(outputs=["a//b"]),
                "'a//b' is not a valid key expression"),
    "endpoint off loopback": (lambda f: f["zenoh"].update(endpoint="tcp/10.1.2.3:7447"),
                              "is not on loopback; only a hub machine with remote: true"),
    "endpoint port 0": (lambda f: f["zenoh"].update(endpoint="tcp/127.0.0.1:0"),
                        "needs a fixed port"),
    "endpoint syntax": (lambda f: f["zenoh"].update(endpoint="127.0.0.1:7447"),
                        "zenoh.endpoint: '127.0.0.1:7447' is not an endpoint"),
    "machine host": (lambda f: f.update(machines={"local": {"host": "10.0.0.5"}}),
                     "machines.local.host: '10.0.0.5' is not on loopback"),
    "listen off loopback": (lambda f: f["zenoh"].update(listen={"local": ["tcp/0.0.0.0:0"]}),
                            "zenoh.listen.local: 'tcp/0.0.0.0:0' is not on loopback"),
    "remote plain tcp": (lambda f: _remote(f, proto="tcp"), "leaves the machine: use tls/"),
    "tls without a ca": (lambda f: (_remote(f), f["zenoh"].pop("tls")),
                         "zenoh.tls.root_ca: tls/ and quic/ endpoints need the CA"),
    "tls listener without a certificate": (
        lambda f: (_remote(f), [f["machines"]["robot"].pop(k) for k in ("certificate",
                                                                        "private_key")]),
        "machines.robot: listens on tls/ or quic/ endpoints; set its certificate"),
    "half a key pair": (lambda f: (_remote(f), f["machines"]["hub"].pop("private_key")),
                        "machines.hub: certificate and private_key go together"),
    "missing pem file": (lambda f: (_remote(f), f["zenoh"]["tls"].update(root_ca="no.pem")),
                         "zenoh.tls.root_ca: 'no.pem' ("),
    "remote without listen": (lambda f: _remote(f, listen=False),
                              "zenoh.listen.robot: machine 'robot' is remote"),
    "hub on loopback": (lambda f: f.update(machines={"local": {}, "robot": {}})
                        or f["operators"]["ticker"].update(machine="robot"),
                        "machines.robot: runs operators but the hub endpoint"),
    "fixed listen port": (lambda f: f["zenoh"].update(listen={"local": ["tcp/127.0.0.1:7000"]})
                          or f["operators"].update(other=copy.deepcopy(f["operators"]["ticker"])),
                          "has a fixed port but 2 operators listen there"),
    "supervisor": (lambda f: f["supervisor"].update(max_restarts=-1, backof=1),
                   "supervisor: unknown key 'backof'"),
    "reserved name": (lambda f: f["operators"].update(zenoh={"module": str(TICKER)}),
                      "operators.zenoh: operator names are lower-case identifiers"),
}


@pytest.mark.parametrize("case", sorted(ERRORS))
def test_errors_name_the_file_the_place_and_the_expectation(tmp_path, case):
    mutate, expected = ERRORS[case]
    flow = ticker_flow(7447, tmp_path / "m")
    mutate(flow)
    _pems(tmp_path)
    path = write(tmp_path, flow)
    with pytest.raises(DataflowError) as info:
        load_dataflow(path)
    text = str(info.value)
    assert text.startswith(str(path)), text
    assert expected in text, text


def test_errors_in_raw_text(tmp_path):
    cases = {
        "version: 1\nversion: 1\noperators: {}\n": "duplicate key 'version'",
        "version: [1\n": "not valid YAML",
        "- a\n- b\n": "expected a mapping at the top",
        "version: 1\n": "operators: expected a mapping",
    }
    for text, expected in cases.items():
        path = tmp_path / "x.yaml"
        path.write_text(text)
        with pytest.raises(DataflowError, match=expected):
            load_dataflow(path)
    with pytest.raises(DataflowError, match="cannot read the file"):
        load_dataflow(tmp_path / "missing.yaml")


def test_set_errors(tmp_path):
    path = write(tmp_path, ticker_flow(7447, tmp_path / "m"))
    with pytest.raises(DataflowError, match="--set nosuch.x: no operator 'nosuch'"):
        load_dataflow(path, ["nosuch.x=1"])
    with pytest.raises(DataflowError, match="--set ticker.sped: unknown parameter 'sped'"):
        load_dataflow(path, ["ticker.sped=1"])
    with pytest.raises(DataflowError, match="expected key=value"):
        load_dataflow(path, ["ticker.period_s"])
    with pytest.raises(DataflowError, match="expected OPERATOR.PARAM"):
        load_dataflow(path, {"a.b.c": 1})


def test_several_problems_are_reported_together(tmp_path):
    flow = ticker_flow(7447, tmp_path / "m")
    flow["version"] = 3
    flow["operators"]["ticker"]["params"]["sped"] = 1
    with pytest.raises(DataflowError) as info:
        load_dataflow(write(tmp_path, flow))
    assert len(info.value.problems) == 2 and "2 problems" in str(info.value)


def test_remote_machine_with_tls_is_accepted(tmp_path):
    flow = ticker_flow(7447, tmp_path / "m")
    _remote(flow)
    _pems(tmp_path)
    df = load_dataflow(write(tmp_path, flow))
    assert df.operators["ticker"].machine == "robot" and df.hub == "hub"
    cmd = df.command("ticker")
    assert cmd[cmd.index("--listen") + 1] == "tls/192.168.7.2:0"
    # Certificates travel as session settings, resolved against the file's folder.
    assert cmd[cmd.index("--tls-root-ca") + 1] == str(tmp_path / "ca.pem")
    assert cmd[cmd.index("--tls-certificate") + 1] == str(tmp_path / "robot.pem")
    assert cmd[cmd.index("--tls-private-key") + 1] == str(tmp_path / "robot.key")
    assert "--tls-root-ca" not in load_dataflow(write(tmp_path, ticker_flow(
        7447, tmp_path / "m"), "plain.yaml")).command("ticker")
    assert df.select("local") == []
    with pytest.raises(SupervisorError, match="runs on machine 'robot', not 'local'"):
        df.select("local", ["ticker"])
    with pytest.raises(SupervisorError, match="unknown machine 'moon'"):
        df.select("moon")


def test_operator_table_matches_the_codec():
    for name, spec in OPERATORS.items():
        for key in spec.inputs + spec.outputs:
            if "*" not in key:
                assert key in SCHEMA_BY_KEY, f"{name}: {key} has no schema in topnav.transport.bus"


def test_repo_dataflow_yaml():
    path = ROOT / "dataflow.yaml"
    df = load_dataflow(path, check_modules=False)  # structure, keys and endpoints
    assert set(df.operators) <= set(OPERATORS)
    assert all(op.machine == "local" for op in df.operators.values())
    assert parse_endpoint(df.endpoint)[1] == "127.0.0.1"
    assert {op.name for op in df.select("local")} >= {"camera", "planner", "recorder"}
    assert "teleop" not in {op.name for op in df.select("local")}
    missing = [n for n in df.operators if importlib.util.find_spec(f"topnav.operators.{n}") is None]
    if missing:
        pytest.skip(f"operator modules not written yet: {missing}")
    load_dataflow(path)  # parameters against each operator's PARAMS


def test_allow_camera_change_becomes_the_planners_parameter(tmp_path):
    import argparse

    from topnav.cli.common import with_camera_change

    flow = load_dataflow(ROOT / "dataflow.yaml")
    assert flow.operators["planner"].params.get("allow_camera_change") is None  # default
    asked = with_camera_change(flow, argparse.Namespace(allow_camera_change=True))
    assert asked.operators["planner"].params["allow_camera_change"] is True
    # A file without a planner: one line, exit 2 (topnav run parses the flag).
    path = write(tmp_path, ticker_flow(free_port(), tmp_path / "marker"))
    out = subprocess.run([sys.executable, "-m", "topnav", "run", str(path),
                          "--allow-camera-change", "--check"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "planner.allow_camera_change" in lines[0], out.stderr


# --------------------------------------------------------------------------- supervisor


def test_restart_with_backoff_then_give_up(tmp_path):
    marker = tmp_path / "marker"
    flow = ticker_flow(free_port(), marker, crash_after_s=0.2, exit_code=3)
    df = load_dataflow(write(tmp_path, flow))
    sup = Supervisor(df, log_dir=tmp_path / "logs")
    started = time.monotonic()
    assert sup.run(duration=60.0) == 1  # gives up long before the duration
    assert time.monotonic() - started < 30
    assert sup.failed == ["ticker"] and sup.state("ticker") == "failed"
    assert sup.starts("ticker") == 4  # the first start and max_restarts=3 restarts
    events = [(e.event, e.detail) for e in sup.events]
    delays = [d["delay_s"] for e, d in events if e == "restarting"]
    assert delays == [0.1, 0.2, 0.2]  # doubling from 0.1, capped at 0.2
    assert events[-1][0] == "gave_up"
    assert all(d["code"] == 3 for e, d in events if e == "exited")
    # Each restart happened no earlier than its back-off after the crash.
    exits = [e.time for e in sup.events if e.event == "exited"]
    starts = [e.time for e in sup.events if e.event == "started"]
    for crashed, restarted, delay in zip(exits[:-1], starts[1:], delays, strict=True):
        assert restarted - crashed >= delay - 1e-3
    lines = marker_lines(marker)
    assert [e for e, _, _ in lines].count("start") == 4
    assert [e for e, _, _ in lines].count("crash") == 4
    assert "ticker" in (tmp_path / "logs" / "ticker.log").read_text()


def test_a_model_that_does_not_load_fails_the_run_at_once_with_its_line(tmp_path):
    # The real policy operator on a junk model file: one line naming the file, exit
    # SETUP_EXIT, and the supervisor gives up at once instead of restarting five times.
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a model")
    df = project_flow({
        "zenoh.endpoint": f"tcp/127.0.0.1:{free_port()}", "policy.model": str(junk)})
    sup = Supervisor(df, only=["policy"], log_dir=tmp_path / "logs")
    assert sup.run(duration=60.0) == 1
    assert sup.failed == ["policy"] and sup.starts("policy") == 1
    reason = sup.gave_up_on()["policy"]
    assert reason.startswith("policy: ") and str(junk) in reason
    assert "Traceback" not in (tmp_path / "logs" / "policy.log").read_text()


def test_finished_operator_is_not_restarted(tmp_path):
    marker = tmp_path / "marker"
    flow = ticker_flow(free_port(), marker, crash_after_s=0.1, exit_code=0)
    sup = Supervisor(load_dataflow(write(tmp_path, flow)), log_dir=tmp_path / "logs")
    assert sup.run(duration=30.0) == 0
    assert sup.state("ticker") == "finished" and sup.starts("ticker") == 1


def test_hub_carries_operator_traffic_and_stop_is_clean(tmp_path):
    port = free_port()
    marker = tmp_path / "marker"
    df = load_dataflow(write(tmp_path, ticker_flow(port, marker)))
    got: list[dict] = []
    with Supervisor(df, log_dir=tmp_path / "logs") as sup:
        pid = sup.pid("ticker")
        client = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            sub = client.declare_subscriber(
                df.key("test/tick"), lambda s: got.append(decode(s.payload.to_bytes())))
            wait_until(lambda: len(got) >= 3, 20.0, "ticks through the hub")
            sub.undeclare()
        finally:
            client.close()
        assert "ticker" in sup.table() and str(pid) in sup.table()
        assert sup.hub_session is not None
    assert sup.hub_session is None
    assert got[0]["kind"] == "topnav.Event" and got[0]["detail"]["pid"] == pid
    assert sup.state("ticker") == "stopped"
    assert [e for e, _, _ in marker_lines(marker)] == ["start", "stop"]  # SIGINT, clean exit
    assert gone(pid)


def test_operator_ignoring_signals_is_killed(tmp_path):
    marker = tmp_path / "marker"
    flow = ticker_flow(free_port(), marker, ignore_signals=True)
    flow["supervisor"].update(stop_timeout_s=0.3, term_timeout_s=0.3)
    sup = Supervisor(load_dataflow(write(tmp_path, flow)), log_dir=tmp_path / "logs")
    sup.start()
    wait_until(lambda: marker_lines(marker), 20.0, "the ticker to start")
    pid = sup.pid("ticker")
    started = time.monotonic()
    sup.stop()
    assert time.monotonic() - started < 5.0
    assert [e.event for e in sup.events][-2:] == ["killed", "stopped"]
    assert sup.events[-1].detail["code"] == -signal.SIGKILL
    assert gone(pid)


def test_busy_hub_endpoint_is_a_clear_error(tmp_path):
    port = free_port()
    hub = open_session(connect=[], listen=[f"tcp/127.0.0.1:{port}"])
    try:
        sup = Supervisor(load_dataflow(write(tmp_path, ticker_flow(port, tmp_path / "m"))))
        with pytest.raises(SupervisorError, match=f"hub endpoint tcp/127.0.0.1:{port} is in use "
                                                  r"\(another topnav run\?\).*--endpoint"):
            sup.start()
        sup.stop()
    finally:
        hub.close()


# --------------------------------------------------------------------------- topnav run


def two_tickers(tmp_path: Path) -> tuple[dict, Path]:
    """A ticker flow with a second ticker beside the first; (flow, their shared marker)."""
    marker = tmp_path / "marker"
    flow = ticker_flow(free_port(), marker)
    flow["operators"]["second"] = copy.deepcopy(flow["operators"]["ticker"])
    flow["operators"]["second"]["params"]["label"] = "s"
    return flow, marker


def test_topnav_run_prints_table_and_stops_children_on_sigint(tmp_path):
    flow, marker = two_tickers(tmp_path)
    flow["operators"]["idle"] = {**copy.deepcopy(flow["operators"]["ticker"]), "autostart": False}
    path = write(tmp_path, flow)

    proc = subprocess.Popen(
        [sys.executable, "-m", "topnav", "run", str(path), "--log-dir", str(tmp_path / "logs")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        wait_until(lambda: len([e for e in marker_lines(marker) if e[0] == "start"]) == 2,
                   30.0, "both operators to start")
        wait_until(lambda: any(line.startswith("second") for line in lines), 5.0, "the table")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=5)
    table = {line.split()[0]: line.split() for line in lines if line.split()}
    pids = {int(table[name][2]) for name in ("ticker", "second")}
    assert table["idle"][2] == "-"
    assert "test/tick" in table["ticker"][4] and table["ticker"][1] == "local"
    events = marker_lines(marker)
    assert {pid for e, pid, _ in events if e == "start"} == pids
    assert {pid for e, pid, _ in events if e == "stop"} == pids  # each stopped cleanly
    assert all(gone(pid) for pid in pids)


def test_a_sigkilled_topnav_run_leaves_no_operator_alive(tmp_path):
    # Each operator is in its own session, so nothing but the parent-death signal
    # (runtime.end_with_supervisor) ends it with its launcher.
    flow, marker = two_tickers(tmp_path)
    path = write(tmp_path, flow)
    proc = subprocess.Popen([sys.executable, "-m", "topnav", "run", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        wait_until(lambda: len([e for e in marker_lines(marker) if e[0] == "start"]) == 2,
                   30.0, "both operators to start")
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    pids = {pid for e, pid, _ in marker_lines(marker) if e == "start"}
    wait_until(lambda: all(gone(pid) for pid in pids), 2.0, "the orphaned operators to end")


def test_a_second_run_on_a_busy_endpoint_says_so_in_one_line(tmp_path):
    port = free_port()
    flow = ticker_flow(port, tmp_path / "m")
    path = write(tmp_path, flow)
    first = subprocess.Popen([sys.executable, "-m", "topnav", "run", str(path)],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                             cwd=tmp_path)
    try:
        wait_until(lambda: bool(marker_lines(tmp_path / "m")), 30.0, "the first run")
        out = subprocess.run([sys.executable, "-m", "topnav", "run", str(path)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2
        assert len(out.stderr.strip().splitlines()) == 1, out.stderr
        assert f"tcp/127.0.0.1:{port} is in use" in out.stderr and "--endpoint" in out.stderr
        other = free_port()
        out = subprocess.run([sys.executable, "-m", "topnav", "run", str(path), "--endpoint",
                              f"tcp/127.0.0.1:{other}", "--duration", "1", "--only", "ticker",
                              "--set", "ticker.marker="], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0, out.stderr
        assert f"tcp/127.0.0.1:{other}" in out.stdout + out.stderr
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(timeout=20)


def test_topnav_run_bad_file_and_only(tmp_path):
    flow = ticker_flow(free_port(), tmp_path / "m")
    path = write(tmp_path, flow)
    run = [sys.executable, "-m", "topnav", "run", str(path)]
    out = subprocess.run([*run, "--set", "ticker.sped=1"], capture_output=True, text=True)
    assert out.returncode == 2 and "unknown parameter 'sped'" in out.stderr
    out = subprocess.run([*run, "--only", "nope"], capture_output=True, text=True)
    assert out.returncode == 2 and "--only 'nope': no such operator" in out.stderr
    out = subprocess.run([*run, "--check"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.splitlines()[1].split()[0] == "OPERATOR"
    assert not os.path.exists(tmp_path / "m")  # --check starts nothing


@pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="needs openssl")
def test_the_two_machine_example_splits_perception_from_the_robot(tmp_path):
    # Its certificates made as its header says (the test CA of tests/test_remote.py).
    from test_remote import _certificates

    (tmp_path / "certs").mkdir()
    _certificates(tmp_path / "certs", {"robot": "192.168.1.10", "perception": "192.168.1.20"})
    path = tmp_path / "two-machines.yaml"
    path.write_text((ROOT / "examples" / "two-machines.yaml").read_text())
    df = load_dataflow(path)
    assert {op.name for op in df.select("perception")} == {"embedding", "registration"}
    robot = {op.name for op in df.select("robot")}
    assert {"camera", "map", "policy", "planner", "watchdog", "recorder"} <= robot
    assert df.endpoint.startswith("tls/") and df.hub == "robot"
    assert df.operators["registration"].params["device"] == "cuda"


def test_run_with_fewer_operators_waits_only_for_those_that_start():
    from conftest import project_flow

    from topnav.cli.run import waiting_for_started

    flow = project_flow({"camera.wait_for": ["map", "planner", "recorder", "task"]})
    trimmed = waiting_for_started(flow, "local", ["camera", "teleop", "recorder"])
    # "task" names no operator (a task's observer): kept; map and planner do not start.
    assert trimmed.operators["camera"].params["wait_for"] == ["recorder", "task"]
    assert waiting_for_started(flow, "local", None) is flow
