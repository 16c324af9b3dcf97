"""The full-size robustness experiments of docs/robustness.md (issue 11 parts 3, 5, 6).

Writes JSON results under docs/robustness-data/ and figures under docs/figures/:

    .venv/bin/python benchmarks/robustness_experiments.py robustness [--workers 2]
    .venv/bin/python benchmarks/robustness_experiments.py gravity [--steps 21] [--workers 2]
    .venv/bin/python benchmarks/robustness_experiments.py gravity-fine [--steps 61]  # after gravity
    .venv/bin/python benchmarks/robustness_experiments.py force-direction-fine [--workers 2]
    .venv/bin/python benchmarks/robustness_experiments.py map [--grid 9] [--samples 100] [--workers 2]
    .venv/bin/python benchmarks/robustness_experiments.py baselines [--trials 40] [--workers 2]
    .venv/bin/python benchmarks/robustness_experiments.py external-force [--trials 80] [--workers 2]
    .venv/bin/python benchmarks/robustness_experiments.py psi-newtons [--samples 72]
    .venv/bin/python benchmarks/robustness_experiments.py plot      # re-plot stored results
    .venv/bin/python benchmarks/robustness_experiments.py tables    # markdown tables of them

Monte-Carlo sizes live here (the tests run small versions). Every number depends on
the seeds only (serial and --workers give the same JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from contextlib import nullcontext
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "robustness-data"
FIGURES = ROOT / "docs" / "figures"
CASES = (
    "cube-palm-x-velocity",
    "finger-slide-positions",
    "cube-palm-six-modes",
    "cube-palm-rough-x-velocity",
)


def _pool(workers: int | None):
    if not workers:
        return nullcontext(None)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))


def _write(name: str, doc: dict) -> None:
    DATA.mkdir(parents=True, exist_ok=True)
    (DATA / f"{name}.json").write_text(json.dumps(doc, indent=1) + "\n")


def _merge(old: dict, new: dict, order: list[str]) -> dict:
    """``old`` with the fields of ``new`` (a run of some of the case's fields) replaced."""
    fields = new["perturbations"]
    out = dict(old)
    out["perturbations"] = [f for f in order if f in fields or f in old["perturbations"]]
    out["ranges"] = {**old["ranges"], **new["ranges"]}
    out["spearman"] = {**old["spearman"], **new["spearman"]}
    by_label = {m["label"]: m for m in new["modes"]}
    modes = []
    for m in old["modes"]:
        n = by_label[m["label"]]
        m = dict(m)
        for key in ("break_away", "holds", "kept_mean"):
            m[key] = {**m[key], **{f: n[key][f] for f in fields}}
        m["censored"] = [
            f
            for f in out["perturbations"]
            if f in (set(m["censored"]) - set(fields)) | set(n["censored"])
        ]
        modes.append(m)
    out["modes"] = modes
    return out


def robustness(args: argparse.Namespace) -> None:
    """Every case with all its fields, or with --fields only those (merged into the stored
    result of the case's other fields)."""
    import dataclasses

    from sgenv.robustness import load_case, run_robustness

    for name in args.cases or CASES:
        t0 = time.perf_counter()
        case = load_case(name)
        order = [p.field for p in case.perturbations]
        if args.fields:
            case = dataclasses.replace(
                case, perturbations=tuple(p for p in case.perturbations if p.field in args.fields)
            )
        with _pool(args.workers) as pool:
            result = run_robustness(case, executor=pool)
        doc = result.to_dict()
        path = DATA / f"robustness-{name}.json"
        if args.fields and path.exists():
            doc = _merge(json.loads(path.read_text()), doc, order)
        _write(f"robustness-{name}", doc)
        print(f"{name}: {time.perf_counter() - t0:.0f} s, spearman {doc['spearman']}")
        for m in doc["modes"]:
            print(
                f"  {m['label']:28s} psi {m['psi']:.3f} dm_g {m['disturbance_margin']} break {m['break_away']}"
            )
    plot(args)


def gravity(args: argparse.Namespace) -> None:
    """Disturbance margin along gravity (LP, N) against the simulated break-away of a
    constant force on the object along gravity, each plan swept finely: 0 .. 2 x its
    margin (capped at the field's 100 N bound) in --steps sizes."""
    import dataclasses

    from sgenv.robustness import PerturbRange, load_case, run_robustness

    rows = []
    t0 = time.perf_counter()
    for name in ("cube-palm-six-modes", "finger-slide-positions"):
        case = load_case(name)
        for entry in case.entries:
            single = dataclasses.replace(
                case, entries=(entry,), perturbations=(PerturbRange("external_force_y", -1.0, 0.0),)
            )
            margin = (
                run_robustness(dataclasses.replace(single, steps=2, trials=1))
                .entries[0]
                .disturbance_margin
            )
            top = min(100.0, 2.0 * margin) if margin else 100.0
            single = dataclasses.replace(
                single,
                steps=args.steps,
                perturbations=(PerturbRange("external_force_y", -top, 0.0),),
            )
            with _pool(args.workers) as pool:
                r = run_robustness(single, executor=pool).entries[0]
            sizes = PerturbRange("external_force_y", -top, 0.0).sizes(args.steps)
            b = r.break_away["external_force_y"]
            nxt = None if b is None else next((float(x) for x in sizes if x > b + 1e-12), None)
            rows.append(
                {
                    "case": name,
                    "label": entry.label,
                    "psi": r.psi,
                    "margin_n": margin,
                    "break_away_n": b,
                    "first_failed_n": nxt,
                    "censored": "external_force_y" in r.censored,
                    "step_n": float(sizes[1] - sizes[0]),
                    "holds": r.holds["external_force_y"],
                }
            )
            print(
                f"  {name:24s} {entry.label:28s} margin {margin:7.2f} N  sim holds to {b} N, fails at {nxt} N"
            )
    _write(
        "gravity-margin", {"steps": args.steps, "rows": rows, "wall_s": time.perf_counter() - t0}
    )


def gravity_fine(args: argparse.Namespace) -> None:
    """The cube-palm pivots of the gravity sweep again, finely: --steps sizes (default 61)
    over the window between one coarse step below the last size that held and one above
    the first that failed (docs/robustness-data/gravity-margin.json), the same 3 trials.
    The pivots' coarse brackets (10 % of the margin) straddle the 20 % line."""
    import dataclasses

    from sgenv.robustness import PerturbRange, load_case, run_robustness

    coarse = {
        r["label"]: r
        for r in json.loads((DATA / "gravity-margin.json").read_text())["rows"]
        if r["case"] == "cube-palm-six-modes"
    }
    steps = 61 if args.steps == 21 else args.steps  # 21 is the coarse sweep's default
    case = load_case("cube-palm-six-modes")
    rows = []
    t0 = time.perf_counter()
    for entry in case.entries:
        if not entry.label.startswith(("sfff", "fsff")):
            continue
        c = coarse[entry.label]
        lo = c["break_away_n"] - c["step_n"]
        hi = c["first_failed_n"] + c["step_n"]
        field = PerturbRange("external_force_y", -hi, -lo)
        single = dataclasses.replace(case, entries=(entry,), perturbations=(field,), steps=steps)
        with _pool(args.workers) as pool:
            r = run_robustness(single, executor=pool).entries[0]
        sizes = field.sizes(steps)
        holds = r.holds["external_force_y"]
        # the last size held before the first failure (sizes grow from lo)
        first_fail = next((i for i, h in enumerate(holds) if not h), None)
        rows.append(
            {
                "label": entry.label,
                "margin_n": r.disturbance_margin,
                "window_n": [float(sizes[0]), float(sizes[-1])],
                "step_n": float(sizes[1] - sizes[0]),
                "holds_to_n": None if first_fail in (None, 0) else float(sizes[first_fail - 1]),
                "fails_at_n": None if first_fail is None else float(sizes[first_fail]),
                "holds": holds,
            }
        )
        print(f"  {entry.label:28s} margin {r.disturbance_margin:.3f} N: {rows[-1]}")
    _write(
        "gravity-margin-fine",
        {"steps": steps, "trials": case.trials, "rows": rows, "wall_s": time.perf_counter() - t0},
    )


def force_direction_fine(args: argparse.Namespace) -> None:
    """The force-direction break-away of every plan with a finite Φ_c, finely: each sign
    of the error alone (one-sided windows), 13 sizes 0.005 rad apart over Φ_c ± 0.03 rad,
    the case's trials. The coarse sweep (0.02 rad) put Φ_c inside or within 0.012 rad of
    every bracket but could not order llff (Φ_c 0.108) and sfff (0.127) on cube-palm."""
    import dataclasses

    from sgenv.robustness import PerturbRange, load_case, run_robustness

    half, steps = 0.03, 13
    rows = []
    t0 = time.perf_counter()
    for name in ("cube-palm-x-velocity", "cube-palm-six-modes", "cube-palm-rough-x-velocity"):
        case = load_case(name)
        for entry in case.entries:
            probe = PerturbRange("force_direction_error", 0.0, 0.01)
            phi_c = (
                run_robustness(
                    dataclasses.replace(
                        case, entries=(entry,), perturbations=(probe,), steps=2, trials=1
                    )
                )
                .entries[0]
                .phi_c
            )
            if not math.isfinite(phi_c):
                continue
            row: dict = {"case": name, "label": entry.label, "phi_c": phi_c}
            for sign, key in ((1.0, "positive"), (-1.0, "negative")):
                lo, hi = sorted((sign * max(phi_c - half, 0.0), sign * (phi_c + half)))
                field = PerturbRange("force_direction_error", lo, hi)
                single = dataclasses.replace(
                    case, entries=(entry,), perturbations=(field,), steps=steps
                )
                with _pool(args.workers) as pool:
                    r = run_robustness(single, executor=pool).entries[0]
                sizes = field.sizes(steps)
                holds = r.holds["force_direction_error"]
                first_fail = next((i for i, h in enumerate(holds) if not h), None)
                row[key] = {
                    "window_rad": [float(sizes[0]), float(sizes[-1])],
                    "holds_to_rad": None
                    if first_fail in (None, 0)
                    else float(sizes[first_fail - 1]),
                    "fails_at_rad": None if first_fail is None else float(sizes[first_fail]),
                    "holds": holds,
                }
            rows.append(row)
            print(
                f"  {name:28s} {entry.label:24s} phi_c {phi_c:.4f}: "
                f"+ {row['positive']['holds_to_rad']}/{row['positive']['fails_at_rad']}  "
                f"- {row['negative']['holds_to_rad']}/{row['negative']['fails_at_rad']}"
            )
    _write(
        "force-direction-fine",
        {"steps": steps, "half_window_rad": half, "rows": rows, "wall_s": time.perf_counter() - t0},
    )


def control_law_map(args: argparse.Namespace) -> None:
    from sgenv.robustness import run_control_law_map

    t0 = time.perf_counter()
    with _pool(args.workers) as pool:
        result = run_control_law_map(grid=args.grid, executor=pool)
    doc = result.to_dict()
    _write("control-law-map", doc)
    print(
        f"map {args.grid}x{args.grid}: {time.perf_counter() - t0:.0f} s, confusion {doc['confusion']}, "
        f"agreement {doc['agreement']:.3f}"
    )
    # random objects: both corners, the height (hand.y: the finger on the top face) and the
    # mass (0.1..0.4 kg; the nominal block is 0.1 m tall and 0.2 kg)
    t0 = time.perf_counter()
    with _pool(args.workers) as pool:
        result = run_control_law_map(
            grid=None,
            samples=args.samples,
            seed=args.seed,
            executor=pool,
            ranges={"env.0.x": (0.035, 0.2), "env.1.x": (-0.2, 0.025), "hand.y": (0.03, 0.3)},
            mass_range=(0.1, 0.4),
        )
    doc = result.to_dict()
    _write("control-law-samples", doc)
    print(
        f"samples {args.samples}: {time.perf_counter() - t0:.0f} s, confusion {doc['confusion']}, "
        f"agreement {doc['agreement']:.3f}"
    )
    plot(args)


def baselines(args: argparse.Namespace) -> None:
    from sgenv.baselines import BASELINE_TASKS, run_baselines

    with _pool(args.workers) as pool:
        doc = run_baselines(
            args.tasks or BASELINE_TASKS,
            trials=args.trials,
            seed=args.seed,
            randomization=args.randomize,
            executor=pool,
        ).to_dict()
    _write(args.name or f"baselines-{args.randomize}", doc)
    for row in doc["rows"]:
        print(
            f"  {row['task']:13s} {row['baseline']:16s} {row['successes']:3d}/{row['trials']} "
            f"ci95 [{row['ci95'][0]:.2f}, {row['ci95'][1]:.2f}]  {row.get('mode')}  {row['failures']}"
        )


#: The push tasks whose two orders part (docs/robustness.md §3): Φ_g-only's slide
#: against the planner's pivot.
PUSH_TASKS = ("cube-push", "cube-push-offset", "tall-box-push")


def external_force(args: argparse.Namespace) -> None:
    """The three baselines on the push tasks under ``external-force.yaml`` (the default
    randomization plus a constant external force on the object), and, per trial, the
    outcome the disturbance margin (LP, N) predicts for the mode each ranking picks at
    the task's initial scene: kept when the drawn force is below the margin along its
    direction (the object's weight as a load, gravity on as in the simulation)."""
    from planner_service.core.disturbance_margin import disturbance_margin
    from sgenv.baselines import baseline_planner, run_baselines
    from sgenv.env import SharedGraspEnv
    from sgenv.robustness import confusion_matrix
    from sgenv.tasks import load_task

    t0 = time.perf_counter()
    tasks = args.tasks or list(PUSH_TASKS)
    with _pool(args.workers) as pool:
        result = run_baselines(
            tasks, trials=args.trials, seed=args.seed, randomization="external-force", executor=pool
        )
    doc = result.to_dict()
    predictions = []
    for task_name, baseline, summary in result.summaries:
        if baseline == "position":
            continue
        task = load_task(task_name)
        env = SharedGraspEnv(None, task_name)
        try:
            env.reset(seed=0)
            scene, goal = env.initial_scene, env.stage_goal()
        finally:
            env.close()
        best = baseline_planner(baseline).plan(scene, goal).best
        assert best is not None, f"{task_name}: no plan at the initial scene"
        mode = best.mode
        forces = [
            (float(r.perturbation["external_force_x"]), float(r.perturbation["external_force_y"]))
            for r in summary.rows
        ]
        # One program for the plan, every trial's direction (+inf: unbounded).
        margins = disturbance_margin(
            scene,
            mode,
            directions=[(fx, fy, 0.0) for fx, fy in forces],
            weight_load=True,
            goal=goal,
        ).margins
        predicted = [math.hypot(*f) < m.margin for f, m in zip(forces, margins, strict=True)]
        confusion = confusion_matrix(predicted, [r.success for r in summary.rows])
        predictions.append(
            {
                "task": task.name,
                "baseline": baseline,
                "mode": mode,
                "predicted_successes": sum(predicted),
                "confusion": confusion,
                "agreement": (confusion["tp"] + confusion["tn"]) / len(summary.rows),
            }
        )
    doc["predictions"] = predictions
    doc["wall_s"] = time.perf_counter() - t0
    _write(args.name or "baselines-external-force", doc)
    for row in doc["rows"]:
        print(
            f"  {row['task']:16s} {row['baseline']:11s} {row['successes']:3d}/{row['trials']} "
            f"ci95 [{row['ci95'][0]:.3f}, {row['ci95'][1]:.3f}]  {row['failures']}"
        )
    for p in predictions:
        print(
            f"  {p['task']:16s} {p['baseline']:11s} {p['mode']}: predicted "
            f"{p['predicted_successes']}, {p['confusion']}, agreement {p['agreement']:.3f}"
        )


def psi_newtons(args: argparse.Namespace) -> None:
    """The paper's reading of K_F Ψ as "the minimal magnitude of the disturbance force
    that can change mode", tested on every plan of the bundled cases: K_F Ψ against the
    smallest disturbance margin (LP, N) over --samples force directions on the object
    (its weight as a load), and Spearman's ρ between Ψ and that margin."""
    from planner_service.core.disturbance_margin import disturbance_margin
    from sgenv.robustness import load_case, spearman

    rows = []
    for name in CASES:
        for e in load_case(name).entries:
            d = disturbance_margin(
                e.scene,
                e.mode,
                goal=e.goal,
                polar=args.samples,
                weight_load=e.scene.object is not None,
            )
            forces = [m for m in d.margins if m.kind == "force"]
            weakest = min(forces, key=lambda m: m.margin)
            rows.append(
                {
                    "case": name,
                    "label": e.label,
                    "mode": e.mode,
                    "psi": d.psi,
                    "kf_psi_n": d.force_magnitude * d.psi,
                    "min_margin_n": weakest.margin,
                    "weakest_angle": weakest.angle,
                }
            )
            r = rows[-1]
            print(
                f"  {name:28s} {e.label:26s} Ψ {r['psi']:.3f}  K_F Ψ {r['kf_psi_n']:5.2f} N  "
                f"min margin {r['min_margin_n']:6.2f} N"
            )
    rho = spearman([r["psi"] for r in rows], [r["min_margin_n"] for r in rows])
    per_case = {}
    for name in CASES:
        mine = [r for r in rows if r["case"] == name]
        rho_case = spearman([r["psi"] for r in mine], [r["min_margin_n"] for r in mine])
        if rho_case is not None:  # None: one Ψ for every plan of the case
            per_case[name] = rho_case
    _write(
        "psi-newtons",
        {"directions": args.samples, "rows": rows, "spearman": rho, "spearman_per_case": per_case},
    )
    print(f"  Spearman ρ(Ψ, min margin) over {len(rows)} plans: {rho}; per case {per_case}")


def plot(args: argparse.Namespace) -> None:
    from sgenv.figures import plot_break_away, plot_control_law_map

    FIGURES.mkdir(parents=True, exist_ok=True)
    docs = [
        json.loads((DATA / f"robustness-{n}.json").read_text())
        for n in CASES
        if (DATA / f"robustness-{n}.json").exists()
    ]
    for d in docs:
        plot_break_away([d], FIGURES / f"robustness-{d['case']}.png")
    for name in ("control-law-map", "control-law-samples"):
        if (DATA / f"{name}.json").exists():
            plot_control_law_map(
                json.loads((DATA / f"{name}.json").read_text()), FIGURES / f"{name}.png"
            )


def _f(x, spec=".3f"):
    return "–" if x is None else format(x, spec)


def tables(args: argparse.Namespace) -> None:
    """Markdown tables of the stored results (docs/robustness.md, README)."""
    for n in CASES:
        path = DATA / f"robustness-{n}.json"
        if not path.exists():
            continue
        d = json.loads(path.read_text())
        fields = d["perturbations"]
        print(
            f"\n**{n}** ({d['steps']} sizes x {d['trials']} trials; `+`: held at the largest size)\n"
        )
        print("| plan | Ψ | Φ_g | Φ_c | margin along gravity (N) | " + " | ".join(fields) + " |")
        print("|---|---|---|---|---|" + "---|" * len(fields))
        for m in d["modes"]:
            cells = []
            for f in fields:
                b = m["break_away"][f]
                cells.append(
                    ("< first" if b is None else f"{b:.3g}") + ("+" if f in m["censored"] else "")
                )
            print(
                f"| {m['label']} | {_f(m['psi'])} | {_f(m['phi_g'])} | {_f(m['phi_c'])} | "
                f"{_f(m['disturbance_margin'], '.2f')} | " + " | ".join(cells) + " |"
            )
        print(
            "| Spearman ρ(Ψ, break-away) | | | | | "
            + " | ".join(_f(d["spearman"][f], ".2f") for f in fields)
            + " |"
        )
        from sgenv.robustness import spearman

        phi_c = [math.inf if m["phi_c"] is None else m["phi_c"] for m in d["modes"]]
        print(
            "| Spearman ρ(Φ_c, break-away) | | | | | "
            + " | ".join(
                _f(spearman(phi_c, [m["break_away"][f] for m in d["modes"]]), ".2f") for f in fields
            )
            + " |"
        )
    docs = [
        json.loads((DATA / f"robustness-{n}.json").read_text())
        for n in CASES
        if (DATA / f"robustness-{n}.json").exists()
    ]
    if len(docs) > 1:
        from sgenv.robustness import spearman

        fields = [f for f in docs[0]["perturbations"] if all(f in d["perturbations"] for d in docs)]
        # pooled over every plan of every case: sizes are comparable within a field
        pooled = {
            f: spearman(
                [m["psi"] for d in docs for m in d["modes"]],
                [m["break_away"][f] for d in docs for m in d["modes"]],
            )
            for f in fields
        }
        pooled_c = {
            f: spearman(
                [math.inf if m["phi_c"] is None else m["phi_c"] for d in docs for m in d["modes"]],
                [m["break_away"][f] for d in docs for m in d["modes"]],
            )
            for f in fields
        }
        n = sum(len(d["modes"]) for d in docs)
        print(
            f"\nPooled over the {n} plans of the {len(docs)} cases: "
            + ", ".join(f"ρ(Ψ, {f}) = {_f(r, '.2f')}" for f, r in pooled.items())
            + "; "
            + ", ".join(f"ρ(Φ_c, {f}) = {_f(r, '.2f')}" for f, r in pooled_c.items())
        )
    path = DATA / "gravity-margin.json"
    if path.exists():
        d = json.loads(path.read_text())
        print(f"\n**Along gravity** ({d['steps']} sizes from 0 to 2 x the margin)\n")
        print(
            "| plan | margin (N, LP) | simulated: holds to (N) | fails at (N) | margin / sim (interval) |"
        )
        print("|---|---|---|---|---|")
        for r in d["rows"]:
            lo, hi = r["break_away_n"], r["first_failed_n"]
            if lo is None or r["margin_n"] is None:
                ratio = "–"
            elif hi is None:
                ratio = f"≤ {r['margin_n'] / lo:.2f}"
            else:
                ratio = (
                    f"{r['margin_n'] / hi:.2f} .. {r['margin_n'] / lo:.2f}"
                    if lo > 0
                    else f"≥ {r['margin_n'] / hi:.2f}"
                )
            print(
                f"| {r['case']}: {r['label']} | {_f(r['margin_n'], '.2f')} | {_f(lo, '.2f')} | {_f(hi, '.2f')} | {ratio} |"
            )
    path = DATA / "gravity-margin-fine.json"
    if path.exists():
        d = json.loads(path.read_text())
        print(
            f"\n**Along gravity, the pivots finely** ({d['steps']} sizes x {d['trials']} trials "
            "between the coarse bracket's neighbours)\n"
        )
        print(
            "| plan | margin (N, LP) | window (N) | step (N) | holds to (N) | fails at (N) | margin / sim |"
        )
        print("|---|---|---|---|---|---|---|")
        for r in d["rows"]:
            lo, hi = r["holds_to_n"], r["fails_at_n"]
            ratio = (
                "–"
                if lo is None or hi is None
                else f"{r['margin_n'] / hi:.3f} .. {r['margin_n'] / lo:.3f}"
            )
            w = r["window_n"]
            print(
                f"| {r['label']} | {r['margin_n']:.2f} | {w[0]:.2f} .. {w[1]:.2f} | {r['step_n']:.3f} | "
                f"{_f(lo, '.2f')} | {_f(hi, '.2f')} | {ratio} |"
            )
    for name in ("control-law-map", "control-law-samples"):
        path = DATA / f"{name}.json"
        if path.exists():
            d = json.loads(path.read_text())
            c = d["confusion"]
            print(
                f"\n**{name}** ({d['samples']} objects over {', '.join(d['parameters'])}): agreement "
                f"{100 * d['agreement']:.1f} %\n"
            )
            print("| | simulated: done, mode kept | simulated: failed |")
            print("|---|---|---|")
            print(f"| predicted Ψ > 0 | {c['tp']} | {c['fp']} |")
            print(f"| predicted Ψ ≤ 0 | {c['fn']} | {c['tn']} |")
    for path in sorted(DATA.glob("baselines-*.json")):
        d = json.loads(path.read_text())
        print(f"\n**{path.stem}** (randomization {d['randomization']}, seed {d['seed']})\n")
        print("| task | baseline | successes | rate | Wilson 95 % | failures |")
        print("|---|---|---|---|---|---|")
        for r in d["rows"]:
            fails = ", ".join(f"{v} {k}" for k, v in r["failures"].items()) or "–"
            scene = r.get("scene", "")
            task = r["task"] + (f" on {scene}" if "(" in scene else "")
            print(
                f"| {task} | {r['baseline']} | {r['successes']}/{r['trials']} | {100 * r['success_rate']:.0f} % | "
                f"[{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}] % | {fails} |"
            )
        if d.get("predictions"):
            print(
                "\n| task | baseline (mode) | predicted kept | kept & kept | kept, lost | lost, kept | lost & lost | agreement |"
            )
            print("|---|---|---|---|---|---|---|---|")
            for p in d["predictions"]:
                c = p["confusion"]
                print(
                    f"| {p['task']} | {p['baseline']} ({p['mode']}) | {p['predicted_successes']}/{sum(c.values())} | "
                    f"{c['tp']} | {c['fp']} | {c['fn']} | {c['tn']} | "
                    f"{100 * p['agreement']:.1f} % |"
                )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "what",
        choices=[
            "robustness",
            "gravity",
            "gravity-fine",
            "force-direction-fine",
            "map",
            "baselines",
            "external-force",
            "psi-newtons",
            "plot",
            "tables",
        ],
    )
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--cases", nargs="*")
    parser.add_argument("--fields", nargs="*", help="robustness: run only these fields (merged)")
    parser.add_argument("--grid", type=int, default=9)
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--steps", type=int, default=21)
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="*")
    parser.add_argument("--randomize", default="default")
    parser.add_argument(
        "--name", default=None, help="result file name (docs/robustness-data/NAME.json)"
    )
    args = parser.parse_args()
    {
        "robustness": robustness,
        "gravity": gravity,
        "gravity-fine": gravity_fine,
        "force-direction-fine": force_direction_fine,
        "map": control_law_map,
        "baselines": baselines,
        "external-force": external_force,
        "psi-newtons": psi_newtons,
        "plot": plot,
        "tables": tables,
    }[args.what](args)


if __name__ == "__main__":
    main()
