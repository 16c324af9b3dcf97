"""Figures: ``planner-service plot`` and the plotting functions of ``planner_service.figures``.

Every figure is rendered to a real file and checked to be a valid, non-empty image of
its format (PNG decoded with Pillow and not one flat colour, SVG parsed as XML with an
``<svg>`` root, PDF by its header). The geometry the figures draw is checked against
hand-derived facts: the faces drawn for a cone lie on that cone's boundary, the
finger-slide goal projection is the ray of the wrench ``E = (μ_e, 1, 0)`` of
docs/method.md §5, an arc that wraps past 2π is unrolled into the right pieces.
Bad input exits with code 2, one line on stderr, nothing on stdout and no file.
"""

from __future__ import annotations

import math
import subprocess
import sys
import traceback
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image
from typer.testing import CliRunner

from planner_service import figures
from planner_service.cli import app
from planner_service.cli import plot as plot_cli
from planner_service.core.cones import AngularSet, cone_from_generators
from planner_service.core.planner import analyze, mode_table, select
from planner_service.core.scene import example_path, load_scene
from planner_service.core.wrench_stamping import force_projections

runner = CliRunner()

#: Two bundled scenes of different structure: a palm with two contacts and n_af = 1
#: (cube-palm), a point finger with n_af = 2 (finger-slide).
SCENES = ("cube-palm", "finger-slide")

#: A mode of each scene for ``--kind cones``: the all-fixed mode, whose cones are
#: pointed 3-D cones for the palm (two contacts per group) and a fan for the finger.
ALL_FIXED = {"cube-palm": "ffff", "finger-slide": "fff"}


def run(*args: str):
    return runner.invoke(app, ["plot", *map(str, args)])


def failure(res) -> str:
    """The output and, if the command raised, the traceback of a failed ``run``."""
    if res.exc_info is None:
        return res.output
    return res.output + "".join(traceback.format_exception(*res.exc_info))


def check_image(path: Path) -> None:
    """``path`` is a valid, non-empty image of the format of its suffix."""
    data = path.read_bytes()
    assert len(data) > 1000, f"{path} is only {len(data)} bytes"
    suffix = path.suffix
    if suffix == ".png":
        with Image.open(path) as im:
            im.load()
            assert im.format == "PNG"
            w, h = im.size
            assert w > 100 and h > 100
            lo, hi = zip(*im.convert("RGB").getextrema(), strict=True)
            assert max(hi[c] - lo[c] for c in range(3)) > 100, "a single flat colour"
    elif suffix == ".svg":
        root = ET.fromstring(data)
        assert root.tag.rsplit("}", 1)[-1] == "svg"
        assert len(list(root.iter())) > 20
    else:
        assert data.startswith(b"%PDF-")
        assert b"%%EOF" in data[-64:]


def check_bad(args: list[str], tmp_path: Path, needle: str) -> None:
    res = run(*args)
    assert res.exit_code == 2, res.output
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ") and needle in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == [], "a file was left behind"


def pixels_near(path: Path, colour: str, tol: int = 30) -> int:
    """How many pixels of the PNG are within ``tol`` of the ``#rrggbb`` colour."""
    rgb = np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)])
    with Image.open(path) as im:
        px = np.asarray(im.convert("RGB"), dtype=int)
    return int(np.sum(np.all(np.abs(px - rgb) <= tol, axis=-1)))


# --------------------------------------------------------------------------- the CLI
@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("kind", plot_cli.KINDS)
def test_plot_writes_png_svg_pdf(scene: str, kind: str, tmp_path: Path):
    for suffix in (".png", ".svg", ".pdf"):
        out = tmp_path / f"{kind}{suffix}"
        args = [scene, "--kind", kind, "-o", out]
        if kind == "cones":
            args += ["--mode", ALL_FIXED[scene]]
        res = run(*args)
        assert res.exit_code == 0, failure(res)
        assert res.stdout == ""
        check_image(out)
    # Only the three figures: no temporary file left next to them.
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{kind}{s}" for s in (".png", ".svg", ".pdf")
    )


def test_scene_figure_shows_both_contact_groups(tmp_path: Path):
    out = tmp_path / "scene.png"
    assert run("cube-palm", "--kind", "scene", "--mode", "slff", "-o", out).exit_code == 0
    # Environment contacts are drawn blue, hand contacts orange (figures._COLOURS).
    assert pixels_near(out, figures._COLOURS["env"]) > 200
    assert pixels_near(out, figures._COLOURS["hand"]) > 200


def test_scene_without_object_and_rotated_hand(tmp_path: Path):
    data = yaml.safe_load(example_path("finger-pivot").read_text())
    del data["object"]
    data["hand"] = {"position": [0.0, 0.1], "angle": 0.4}
    data["contacts"]["hand"][0]["normal"] = [math.sin(0.4), -math.cos(0.4)]
    src = tmp_path / "scene.yaml"
    src.write_text(yaml.safe_dump(data))
    out = tmp_path / "scene.svg"
    res = run(src, "--kind", "scene", "-o", out)
    assert res.exit_code == 0, res.output
    check_image(out)


def test_cones_of_an_f_infeasible_mode_are_drawn(tmp_path: Path):
    table = mode_table(load_scene("cube-palm"))
    mode = next(r.mode for r in table.modes if not r.f_feasible)
    out = tmp_path / "cones.png"
    res = run("cube-palm", "--kind", "cones", "--mode", mode, "-o", out)
    assert res.exit_code == 0, res.output
    check_image(out)


def test_projection_with_competing_modes(tmp_path: Path):
    # Slide the cube left (v_O,x = -0.1 in H) under the palm: sliding both corners (llff)
    # is chosen against the modes that lift a corner, so Φ_c is finite.
    data = yaml.safe_load(example_path("cube-palm").read_text())
    data["goal"] = {"G": [[1, 0, 0, 0, 0, 0]], "b": [-0.1]}
    src = tmp_path / "slide.yaml"
    src.write_text(yaml.safe_dump(data))
    best = select(load_scene(str(src))).best
    assert best is not None and math.isfinite(best.phi_c)
    out = tmp_path / "projection.png"
    res = run(src, "--kind", "projection", "-o", out)
    assert res.exit_code == 0, res.output
    check_image(out)
    src.unlink()
    out.unlink()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["cube-palm", "--kind", "nope"], "--kind: unknown kind 'nope'"),
        (
            ["cube-palm", "--kind", "scene", "-o", "{tmp}/x.jpg"],
            "-o: '{tmp}/x.jpg' has format '.jpg'",
        ),
        (["cube-palm", "--kind", "scene", "-o", "{tmp}/x"], "has no suffix"),
        (["cube-palm", "--kind", "cones"], "--mode: required"),
        (["cube-palm", "--kind", "cones", "--mode", "fxff"], "cube-palm: mode: unknown letter"),
        (["cube-palm", "--kind", "cones", "--mode", "fff"], "cube-palm: mode: 'fff' has 3 letters"),
        (["cube-palm", "--kind", "cones", "--mode", "ssff"], "not a feasible contact mode"),
        (["cube-palm", "--kind", "scene", "--mode", "ff"], "cube-palm: mode: 'ff' has 2 letters"),
        # The palm's goal (pivot while sliding) is impossible with everything fixed.
        (["cube-palm", "--kind", "projection", "--mode", "ffff"], "goal_unreachable"),
        (["no-such-scene", "--kind", "scene"], "no-such-scene: example: unknown example"),
    ],
)
def test_bad_input_exits_2_without_a_file(args: list[str], needle: str, tmp_path: Path):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    needle = needle.replace("{tmp}", str(tmp_path))
    if "-o" not in args:
        args += ["-o", str(tmp_path / "figure.png")]
    check_bad(args, tmp_path, needle)


def test_output_into_missing_folders_makes_them(tmp_path: Path):
    out = tmp_path / "new" / "folder" / "scene.png"
    res = run("cube-palm", "--kind", "scene", "-o", str(out))
    assert res.exit_code == 0, res.output
    check_image(out)


def test_output_under_a_file_is_one_line_and_writes_nothing(tmp_path: Path):
    blocker = tmp_path / "figure.png"
    blocker.write_bytes(b"not a folder")
    res = run("cube-palm", "--kind", "scene", "-o", str(blocker / "x.png"))
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert lines == [
        f"error: -o: {blocker / 'x.png'}: cannot write: {blocker} is a file, not a folder"
    ]
    assert blocker.read_bytes() == b"not a folder" and list(tmp_path.iterdir()) == [blocker]


def test_cli_does_not_import_matplotlib():
    code = "import sys, planner_service.cli; print('matplotlib' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------ the drawn geometry
def test_cone_faces_lie_on_the_cone_boundary():
    # A square pyramid around +y: four extreme rays, four planar faces.
    gens = np.array([[1, 2, 1], [-1, 2, 1], [-1, 2, -1], [1, 2, -1]], dtype=float)
    cone = cone_from_generators(gens)
    lines, faces = figures._cone_geometry(cone)
    assert len(lines) == 4 and len(faces) == 4
    units = gens / np.linalg.norm(gens, axis=1, keepdims=True)
    for face in faces:
        assert np.allclose(face[0], 0.0)
        pts = face[1:]
        assert np.allclose(np.linalg.norm(pts, axis=1), 1.0)  # cut at unit length
        # Each face is spanned by two adjacent generators (a shared coordinate ±1/√6
        # of the pyramid's side), so its points are in the cone and on one facet plane.
        ends = [int(np.argmin(np.linalg.norm(units - p, axis=1))) for p in (pts[0], pts[-1])]
        a, b = units[ends[0]], units[ends[1]]
        assert np.sum(np.isclose(a, b)) == 2  # adjacent: they differ in one sign only
        normal = np.cross(a, b)
        assert np.allclose(pts @ normal, 0.0, atol=1e-12)
        assert all(cone.contains(p) for p in pts)


def test_fan_and_ray_geometry():
    fan = cone_from_generators(np.array([[0.3, 1, 0], [-0.3, 1, 0]]))
    lines, faces = figures._cone_geometry(fan)
    assert len(lines) == 2 and len(faces) == 1
    assert np.allclose(faces[0][:, 2], 0.0)  # in the plane τ = 0 of the two forces
    ray = cone_from_generators(np.array([[0, 0, 2.0]]))
    lines, faces = figures._cone_geometry(ray)
    assert faces == [] and len(lines) == 1 and np.allclose(lines[0][1], [0, 0, 1])


def test_unrolled_arc_wraps_past_two_pi():
    s = AngularSet(arcs=((2 * math.pi - 0.1, 0.3),), kind="fan", dimension=2)
    pieces = figures._unrolled_pieces(s, 0.0)
    assert len(pieces) == 1
    assert pieces[0] == pytest.approx((-0.1, 0.2))
    s = AngularSet(arcs=((3.0, 0.5),), kind="fan", dimension=2)
    # Offsets from θ = 0: 3.0 … π, then −π … 3.5 − 2π.
    lo, hi = zip(*figures._unrolled_pieces(s, 0.0), strict=True)
    assert lo == pytest.approx((3.0, -math.pi)) and hi == pytest.approx(
        (math.pi, 3.5 - 2 * math.pi)
    )


def test_finger_slide_goal_projection_is_the_ray_of_E():
    # docs/method.md §5: in mode llf, C_m is the ray E = (μ_e, 1, 0) (scaled, in H).
    scene = load_scene("finger-slide")
    best = select(scene).best
    assert best is not None and best.mode == "llf" and best.hfvc is not None
    proj = force_projections(analyze(scene), "llf", best.hfvc)
    e = np.array([0.3, 1.0, 0.0])
    p = best.hfvc.scaled_force_rows @ e
    assert proj.goal.kind == "ray"
    assert proj.goal.arcs[0][0] == pytest.approx(math.atan2(p[1], p[0]) % (2 * math.pi))
    assert proj.others == {}  # Φ_c = +∞: nothing competes
    assert math.isinf(best.phi_c)


def test_projection_accessor_agrees_with_the_stamped_margin(tmp_path: Path):
    # The accessor's sets give back the procedure's Φ_c at the chosen direction.
    data = yaml.safe_load(example_path("cube-palm").read_text())
    data["goal"] = {"G": [[1, 0, 0, 0, 0, 0]], "b": [-0.1]}
    src = tmp_path / "slide.yaml"
    src.write_text(yaml.safe_dump(data))
    scene = load_scene(str(src))
    best = select(scene).best
    assert best is not None and best.hfvc is not None
    proj = force_projections(analyze(scene), best.mode, best.hfvc)
    a = -best.hfvc.eta_af / np.linalg.norm(best.hfvc.eta_af)
    theta = math.atan2(a[1], a[0]) % (2 * math.pi)
    assert proj.goal.contains(theta)
    assert min(s.distance(theta) for s in proj.others.values()) == pytest.approx(best.phi_c)


# ----------------------------------------------------------- Algorithm 2 and the map
def _trace(names: list[str], n: int) -> dict:
    trace = [
        {
            "values": [0.02 * (1 - k / n) + 0.001 * j for j in range(len(names))],
            "phi_g": 0.1 + 0.1 * k / n,
            "kink": k % 4 == 1,
        }
        for k in range(n)
    ]
    return {
        "scene": "finger-slide",
        "mode": "llf",
        "parameters": names,
        "iterations": n,
        "trace": trace,
        "best": {"values": trace[-1]["values"], "phi_g": trace[-1]["phi_g"]},
    }


@pytest.mark.parametrize("names", [["hand.0.x"], ["hand.0.x", "env.0.friction", "hand.angle"]])
def test_optimization_trace(names: list[str], tmp_path: Path):
    for suffix in (".png", ".svg", ".pdf"):
        out = tmp_path / f"trace{suffix}"
        figures.plot_optimization_trace(_trace(names, 12), out)
        check_image(out)


def _map(n_params: int, with_status: bool) -> dict:
    rng = np.random.default_rng(3)
    samples = []
    for x in rng.uniform(-0.2, 0.2, (60, n_params)):
        phi = max(0.0, 0.15 - abs(float(x[0])))
        status = None
        if with_status:
            status = None if phi == 0 else ("solution" if x[0] < 0.05 else "crashing")
        psi = None if status is None else (phi if status == "solution" else 0.0)
        samples.append({"values": x.tolist(), "phi_g": phi, "status": status, "psi": psi})
    return {
        "scene": "step-crawl",
        "mode": "llf",
        "parameters": [f"env.{i}.x" for i in range(n_params)],
        "nominal": {"values": [0.0] * n_params, "phi_g": 0.15},
        "samples": samples,
    }


@pytest.mark.parametrize("n_params", [1, 2, 3])
@pytest.mark.parametrize("with_status", [False, True])
def test_parameter_map(n_params: int, with_status: bool, tmp_path: Path):
    out = tmp_path / "map.png"
    figures.plot_parameter_map(_map(n_params, with_status), out)
    check_image(out)
    # Feasible samples green, the nominal point black.
    assert pixels_near(out, figures._COLOURS["mode"]) > 50
    assert pixels_near(out, "#000000", tol=10) > 50


def test_feasibility_rule_of_the_map():
    assert figures._feasible({"phi_g": 0.1, "status": None})
    assert figures._feasible({"phi_g": 0.1, "status": "solution"})
    assert not figures._feasible({"phi_g": 0.1, "status": "crashing"})
    assert not figures._feasible({"phi_g": 0.0, "status": None})
    assert figures._feasible({"phi_g": None, "status": None})  # null is +∞ in the JSON


def test_plot_functions_reject_bad_suffix_and_write_nothing(tmp_path: Path):
    with pytest.raises(ValueError, match="path"):
        figures.plot_optimization_trace(_trace(["hand.0.x"], 3), tmp_path / "t.bmp")
    with pytest.raises(ValueError, match="path"):
        figures.plot_parameter_map(_map(2, False), tmp_path / "m.txt")
    bad = _trace(["hand.0.x"], 3)
    bad["trace"][1]["values"] = ["not a number"]
    with pytest.raises(ValueError):
        figures.plot_optimization_trace(bad, tmp_path / "t.png")
    assert list(tmp_path.iterdir()) == []
