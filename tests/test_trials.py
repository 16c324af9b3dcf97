"""sgenv trials: Wilson intervals by hand, the same JSON serial / process pool / dask
cluster, a trial's row independent of the others, MCAP logs that `sgenv replay` reads,
and one-line errors (exit 2, nothing on stdout) for bad input."""

from __future__ import annotations

import json
import math
import multiprocessing
import socket
from concurrent.futures import ProcessPoolExecutor

import pytest
from servers import local_dask_client
from typer.testing import CliRunner

from sgenv.cli import app
from sgenv.perturbation import load_randomization, randomization_from_dict
from sgenv.trials import TrialsSpec, failure_reason, run_trial, run_trials, wilson_interval

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile

runner = CliRunner()

# short trials: 6 control periods of pivot-slide (~0.05 s each)
SPEC = TrialsSpec(task="pivot-slide", seed=5, randomization=load_randomization("default"), steps=6)
N = 4


def _wilson_by_hand(k: int, n: int) -> tuple[float, float]:
    p, z2 = k / n, Z95**2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return centre - half, centre + half


@pytest.mark.parametrize(("k", "n"), [(8, 10), (0, 10), (10, 10), (37, 100)])
def test_wilson_interval_matches_the_hand_formula(k, n):
    assert wilson_interval(k, n) == pytest.approx(_wilson_by_hand(k, n), abs=1e-12)


def test_wilson_8_of_10():
    lo, hi = wilson_interval(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_failure_reasons_are_the_text_before_the_first_colon():
    assert failure_reason("dropped: no hand or no environment contact for 3 periods") == "dropped"
    assert failure_reason("time limit 1.2 s: progress 0.1 of 0.3") == "time limit 1.2 s"
    assert failure_reason("") == "(no reason)"


@pytest.fixture(scope="module")
def serial():
    return run_trials(SPEC, N).to_dict()


def test_summary_counts_its_rows(serial):
    rows = serial["rows"]
    assert [r["trial"] for r in rows] == list(range(N)) and serial["trials"] == N
    assert serial["successes"] == sum(r["success"] for r in rows)
    assert serial["success_rate"] == serial["successes"] / N
    assert serial["ci95"] == list(wilson_interval(serial["successes"], N))
    assert sum(serial["failures"].values()) == N - serial["successes"]
    agreements = [r["agreement"] for r in rows if r["agreement"] is not None]
    assert serial["agreement_mean"] == pytest.approx(sum(agreements) / len(agreements))
    # each row carries exactly its draw
    for r in rows:
        assert r["perturbation"] == SPEC.randomization.draw_values(SPEC.seed, r["trial"])
        assert r["periods"] == 6  # --steps stops the episode (not a task success)
        assert not r["success"] and r["reason"].startswith("stopped after 6 steps")


def test_a_trial_alone_gives_its_row(serial):
    assert run_trial(SPEC, 2).to_dict() == serial["rows"][2]


def test_process_pool_gives_the_serial_json(serial):
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("forkserver")) as pool:
        assert run_trials(SPEC, N, executor=pool, chunk_size=1).to_dict() == serial


@pytest.mark.slow
def test_local_dask_cluster_gives_the_serial_json(serial):
    with local_dask_client(2) as client:
        got = run_trials(SPEC, N, executor=client.get_executor(), chunk_size=1).to_dict()
        cli = runner.invoke(app, _trials_args("--dask", client.scheduler_info()["address"]))
    assert json.dumps(got) == json.dumps(serial)
    assert cli.exit_code == 0, cli.stderr
    assert cli.stdout == runner.invoke(app, _trials_args()).stdout


def test_perturbations_change_the_outcome():
    # without friction at the palm nothing drags the cube along: pivot-slide cannot
    # succeed; the nominal physics succeeds (both under the same seed)
    frictionless = TrialsSpec(
        task="pivot-slide", randomization=randomization_from_dict({"hand_friction_scale": 0.0})
    )
    nominal = TrialsSpec(task="pivot-slide", randomization=load_randomization("none"))
    assert run_trials(nominal, 1).successes == 1
    bad = run_trials(frictionless, 1)
    assert bad.successes == 0 and bad.rows[0].perturbation == {"hand_friction_scale": 0.0}


def _trials_args(*extra: str) -> list[str]:
    return [
        "trials",
        "pivot-slide",
        "--trials",
        "2",
        "--steps",
        "3",
        "--seed",
        "1",
        "--json",
        *extra,
    ]


def test_cli_serial_and_workers_print_the_same_json():
    one = runner.invoke(app, _trials_args())
    two = runner.invoke(app, _trials_args("--workers", "2"))
    assert one.exit_code == 0 and two.exit_code == 0, two.stderr
    assert one.stdout == two.stdout
    doc = json.loads(one.stdout)
    assert set(doc) >= {
        "task",
        "scene",
        "mode",
        "trials",
        "successes",
        "success_rate",
        "ci95",
        "agreement_mean",
        "failures",
        "rows",
    }
    assert (doc["task"], doc["scene"], doc["trials"]) == ("pivot-slide", "cube-palm", 2)


def test_log_dir_writes_one_replayable_mcap_per_trial(tmp_path):
    res = runner.invoke(app, _trials_args("--log-dir", str(tmp_path / "logs")))
    assert res.exit_code == 0, res.stderr
    logs = sorted((tmp_path / "logs").iterdir())
    assert [p.name for p in logs] == ["trial-0000.mcap", "trial-0001.mcap"]
    rows = json.loads(res.stdout)["rows"]
    for path, row in zip(logs, rows, strict=True):
        out = runner.invoke(app, ["replay", str(path)])
        assert out.exit_code == 0, out.stderr
        assert "steps: 3 " in out.stdout and f"seed {row['seed']}" in out.stdout


def test_each_trial_log_records_exactly_the_perturbation_of_its_row(tmp_path):
    """Read with the stock ``mcap`` reader, not sgenv's: the episode header and outcome
    carry every SimPerturbation field, equal to the row's drawn values plus the nominal
    defaults of the fields the randomization does not name; ``sgenv replay`` prints them."""
    import dataclasses

    from mcap.reader import make_reader

    from sgenv.perturbation import SimPerturbation

    res = runner.invoke(app, _trials_args("--log-dir", str(tmp_path / "logs")))
    assert res.exit_code == 0, res.stderr
    rows = json.loads(res.stdout)["rows"]
    names = {f.name for f in dataclasses.fields(SimPerturbation)}
    nominal = dataclasses.asdict(SimPerturbation())
    for row in rows:
        path = tmp_path / "logs" / f"trial-{row['trial']:04d}.mcap"
        with open(path, "rb") as f:
            headers = [
                json.loads(message.data)
                for _, channel, message in make_reader(f).iter_messages()
                if channel.topic == "sgenv/episode"
            ]
        assert [h["event"] for h in headers] == ["start", "end"]
        expected = {**nominal, **row["perturbation"]}
        assert len(row["perturbation"]) >= 5  # the default file names many fields
        for h in headers:
            assert set(h["perturbation"]) == names
            assert h["perturbation"] == expected
        out = runner.invoke(app, ["replay", str(path)])
        assert out.exit_code == 0, out.stderr
        line = next(x for x in out.stdout.splitlines() if x.startswith("perturbation: "))
        drawn = row["perturbation"]["table_friction_scale"]
        assert f"table_friction_scale {drawn:.6g}" in line


def _closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--trials", "0"], "--trials"),
        (["--seed", "-1"], "--seed"),
        (["--workers", "0"], "--workers"),
        (["--randomize", "nope"], "randomization"),
        (["--mode", "xyzzy"], "--mode"),
    ],
)
def test_bad_flags_are_one_line_errors(args, field):
    res = runner.invoke(app, ["trials", "pivot-slide", "--json", *args])
    assert res.exit_code == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and field in lines[0], res.stderr


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (
            "table_fricton_scale: {lo: 0.8, hi: 1.2}\n",
            "table_fricton_scale: unknown perturbation field",
        ),
        ("table_friction_scale: {lo: 1.2, hi: 0.8}\n", "table_friction_scale.hi: must be >= lo"),
        ("hand_friction_scale: {lo: -0.5, hi: 1.0}\n", "hand_friction_scale.lo: must be >= 0"),
        # mu_h 1.2 x 9 = 10.8 exceeds Bullet's 10: the range end cannot be simulated
        (
            "hand_friction_scale: {lo: 1.0, hi: 9.0}\n",
            "hand_friction_scale.hi: cube-palm: cannot simulate",
        ),
    ],
)
def test_bad_randomization_files_are_one_line_errors(tmp_path, text, field):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    res = runner.invoke(app, ["trials", "pivot-slide", "--json", "--randomize", str(path)])
    assert res.exit_code == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: {field}"), res.stderr


def test_unreachable_dask_scheduler_is_a_one_line_error():
    address = f"tcp://127.0.0.1:{_closed_port()}"
    res = runner.invoke(app, [*_trials_args(), "--dask", address, "--dask-timeout", "0.5"])
    assert res.exit_code == 2 and res.stdout == ""
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("error: --dask: ") and address in line
