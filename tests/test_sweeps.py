"""Sweeps that scale out: the same map whatever the executor and the chunking, a real
dask cluster, an unreachable scheduler, and batches of plans in input order.

Every comparison is bit for bit (``==`` on the JSON documents): the work is a pure
function of its points, and the points are drawn up front from per-block seeds.
"""

from __future__ import annotations

import multiprocessing
import socket
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest
from servers import local_dask_client
from typer.testing import CliRunner

from planner_service.cli import app
from planner_service.core.parameter_range import parameter_range
from planner_service.core.planner import select
from planner_service.core.scene import example_names, load_scene
from planner_service.core.sweeps import (
    SAMPLE_BLOCK,
    chunked_map,
    grid_points,
    select_batch,
    uniform_samples,
)

RANGES = {"env.0.x": (-0.2, 0.2), "env.1.x": (-0.2, 0.2)}
N = 40


def step_map(**kwargs) -> dict:
    return parameter_range(
        load_scene("step-crawl"), "llf", RANGES, samples=N, seed=7, hfvc_from_nominal=True, **kwargs
    ).to_dict()


@pytest.fixture(scope="module")
def serial() -> dict:
    return step_map()


# ----------------------------------------------------------------- points
def test_uniform_samples_are_seeded_per_block_not_per_call():
    lo, hi = [-1.0, 0.0, 10.0], [1.0, 0.5, 11.0]
    n = 2 * SAMPLE_BLOCK + 17
    x = uniform_samples(lo, hi, n, seed=5)
    assert x.shape == (n, 3)
    assert np.all((x >= lo) & (x < hi))
    # block k is numpy's generator of SeedSequence(5).spawn(...)[k]
    for k in range(3):
        child = np.random.SeedSequence(5, spawn_key=(k,))
        rows = min(SAMPLE_BLOCK, n - k * SAMPLE_BLOCK)
        expected = np.random.default_rng(child).uniform(lo, hi, size=(rows, 3))
        np.testing.assert_array_equal(x[k * SAMPLE_BLOCK : k * SAMPLE_BLOCK + rows], expected)
    # a shorter sweep is a prefix of a longer one; another seed gives other points
    np.testing.assert_array_equal(uniform_samples(lo, hi, 100, seed=5), x[:100])
    assert not np.array_equal(uniform_samples(lo, hi, 100, seed=6), x[:100])


def test_grid_points_are_the_product_with_the_first_parameter_slowest():
    g = grid_points([0.0, 10.0], [1.0, 12.0], 3)
    expected = [(a, b) for a in (0.0, 0.5, 1.0) for b in (10.0, 11.0, 12.0)]
    assert [tuple(r) for r in g] == expected


def _square(x: int) -> int:
    return x * x


@pytest.mark.parametrize("chunk_size", [1, 3, 100])
def test_chunked_map_keeps_input_order(chunk_size):
    seen: list[int] = []
    with ThreadPoolExecutor(3) as pool:
        out = chunked_map(
            _square, list(range(23)), executor=pool, chunk_size=chunk_size, on_progress=seen.append
        )
    assert out == [i * i for i in range(23)]
    assert seen[-1] == 23 and seen == sorted(seen)
    assert chunked_map(_square, [], chunk_size=chunk_size) == []


# ----------------------------------------------------------------- the same map everywhere
@pytest.mark.parametrize("chunk_size", [1, 7, 1000])
def test_map_does_not_depend_on_chunk_size(serial, chunk_size):
    assert step_map(chunk_size=chunk_size) == serial


def test_map_on_threads_equals_serial(serial):
    with ThreadPoolExecutor(2) as pool:
        assert step_map(executor=pool, chunk_size=5) == serial


def test_map_on_processes_equals_serial(serial):
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("forkserver")) as pool:
        assert step_map(executor=pool, chunk_size=9) == serial


@pytest.mark.slow
def test_map_on_a_local_dask_cluster_equals_serial(serial):
    with local_dask_client(1) as client:
        assert step_map(executor=client.get_executor(), chunk_size=6) == serial


def _closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_dask_scheduler_is_a_one_line_error_naming_the_address(tmp_path):
    address = f"tcp://127.0.0.1:{_closed_port()}"
    png = tmp_path / "map.png"
    res = CliRunner().invoke(
        app,
        [
            "range",
            "step-crawl",
            "--mode",
            "llf",
            "--vary",
            "env.0.x=-0.2:0.2",
            "--samples",
            "4",
            "--dask",
            address,
            "--dask-timeout",
            "0.5",
            "--plot",
            str(png),
            "--json",
        ],
    )
    assert res.exit_code == 2
    assert res.stdout == ""
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("error: --dask: ") and address in line
    assert not png.exists()


def test_cli_workers_give_the_serial_document():
    args = [
        "range",
        "step-crawl",
        "--mode",
        "llf",
        "--vary",
        "env.0.x=-0.2:0.2",
        "--vary",
        "env.1.x=-0.2:0.2",
        "--samples",
        str(N),
        "--seed",
        "7",
        "--hfvc-from-nominal",
        "--json",
    ]
    runner = CliRunner()
    one = runner.invoke(app, args)
    two = runner.invoke(app, [*args, "--workers", "2"])
    assert one.exit_code == 0 and two.exit_code == 0, two.stderr
    assert one.stdout == two.stdout


# ----------------------------------------------------------------- batches of plans
def test_select_batch_is_select_in_input_order():
    scenes = [load_scene(n) for n in sorted(example_names())]
    scenes = [s for s in scenes if s.goal is not None]
    scenes = scenes + scenes[::-1]
    expected = [select(s).to_dict() for s in scenes]
    assert [r.to_dict() for r in select_batch(scenes)] == expected
    with ThreadPoolExecutor(2) as pool:
        got = select_batch(scenes, executor=pool, chunk_size=3)
    assert [r.to_dict() for r in got] == expected
    assert [r.scene for r in got] == [s.name for s in scenes]
    assert len({s.name for s in scenes}) >= 2  # the order is visible in the names
