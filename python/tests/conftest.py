"""Shared fixtures: the `territory` binary of this checkout (TERRITORY_BIN, else
target/release/territory), a policy file it trains, and a live server it serves."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def territory() -> str:
    path = os.environ.get("TERRITORY_BIN", str(ROOT / "target" / "release" / "territory"))
    assert os.access(path, os.X_OK), f"no territory binary at {path}: build it (cargo build --release) or set TERRITORY_BIN"
    return path


def run_json(territory: str, *args: str) -> dict:
    out = subprocess.run([territory, *args], check=True, capture_output=True, text=True).stdout
    return json.loads(out)


@pytest.fixture(scope="session")
def trained(territory, tmp_path_factory) -> pathlib.Path:
    """A policy file with a learned guard pair and invader: one short trial (60 epochs) of the
    paper's game, so every player's weights are something other than zero."""
    out = tmp_path_factory.mktemp("train")
    subprocess.run([territory, "train", "--trials", "1", "--epochs", "60", "--seed", "3", "--out", str(out)],
                   check=True, capture_output=True)
    return out / "policies" / "trial-00.json"


@pytest.fixture(scope="session")
def server(territory, tmp_path_factory):
    """`territory serve` on 127.0.0.1:0 with a throwaway data directory; yields its base URL."""
    data = tmp_path_factory.mktemp("data")
    proc = subprocess.Popen(
        [territory, "serve", "--bind", "127.0.0.1:0", "--no-bootstrap", "--data", str(data)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env={**os.environ, "RUST_LOG": "warn"},
    )
    line = proc.stdout.readline().strip()
    prefix = "territory listening on "
    assert line.startswith(prefix), f"not a ready line: {line!r}"
    yield line[len(prefix):]
    proc.terminate()
    assert proc.wait(timeout=20) == 0
