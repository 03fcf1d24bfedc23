"""The perception configurations the benches compare (topnav.bench.configs)."""

from __future__ import annotations

import argparse

import pytest

from topnav.bench.configs import Config, add_config_args, configs_from_args, parse_config


def parse(argv: list[str], first: Config | None = None) -> list[Config]:
    parser = argparse.ArgumentParser()
    add_config_args(parser)
    return configs_from_args(parser, parser.parse_args(argv), first)


def test_every_combination_once_with_opencv_backends_collapsed() -> None:
    got = parse(["--backend", "sift,disk+lightglue", "--runtime", "torch,openvino",
                 "--max-keypoints", "0,256"], first=Config())
    assert got[0] == Config()  # the reference leads
    assert [c for c in got if c.backend == "sift"] == [Config("sift"),
                                                       Config("sift", max_keypoints=256)]
    disk = [c for c in got[1:] if c.backend == "disk+lightglue"]
    assert len(disk) == 4 and len(set(disk)) == 4
    assert len(got) == len(set(got))


def test_explicit_configurations_and_their_settings() -> None:
    got = parse(["--config", "sift,max_keypoints=500",
                 "--config", "disk+lightglue,runtime=torch,precision=fp32"])
    assert got == [Config("sift", max_keypoints=500),
                   Config("disk+lightglue", "torch", "fp32")]
    assert got[1].backend_config() == {"runtime": "torch", "precision": "fp32"}
    assert Config("aliked+lightglue").backend_config() == {}  # auto: the backend's defaults
    assert got[1].label == "disk+lightglue torch fp32"


def test_lightglue_early_stop_is_a_configuration_of_the_learned_backends() -> None:
    got = parse(["--backend", "sift,aliked+lightglue", "--depth-confidence", "0,0.8,-1"])
    assert got == [Config("sift"), Config("aliked+lightglue"),
                   Config("aliked+lightglue", depth_confidence=0.8),
                   Config("aliked+lightglue", depth_confidence=-1)]
    assert got[2].label == "aliked+lightglue auto auto dc 0.8"
    assert got[2].backend_config() == {"depth_confidence": 0.8}
    assert parse_config("disk+lightglue,depth_confidence=-1").backend_config() == {
        "depth_confidence": -1.0}


@pytest.mark.parametrize("spec, message", [
    ("superglue", "not one of"),
    ("sift,runtime=torch", "sift is OpenCV's"),
    ("sift,depth_confidence=0.9", "sift is OpenCV's"),
    ("disk+lightglue,depth_confidence=1.5", "expected -1"),
    ("disk+lightglue,depth_confidence=high", "expected a number"),
    ("disk+lightglue,max_keypoints=-5", "0 or more"),
    ("disk+lightglue,runtime=tensorrt", "runtime 'tensorrt'"),
    ("disk+lightglue,max_keypoints=many", "whole number"),
    ("disk+lightglue,threads", "KEY=VALUE"),
])
def test_a_bad_configuration_is_named(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_config(spec)


def test_a_bad_list_is_a_usage_error(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        parse(["--runtime", "torch,gpu"])
    assert exc.value.code == 2
    assert "--runtime 'torch,gpu'" in capsys.readouterr().err


def test_a_confidence_out_of_range_is_a_usage_error(capsys) -> None:
    with pytest.raises(SystemExit):
        parse(["--depth-confidence", "0.9,2"])
    assert "--depth-confidence '0.9,2': depth_confidence 2: expected -1" in capsys.readouterr().err
