"""scripts/convert.py: the CLI as a subprocess on files the tests write and on one real take.

Four CLI runs in all (a folder at --jobs 1 and --jobs 2, a Blender-executable simulation, the
bad-argument exit), one bpy subprocess that opens the .blend files, the rest in-process.
"""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from addon import batch
from addon.core import body
from addon.core import rotations as rot
from addon.core.writers import atomic_path, bvh as bvh_writer
from tests.batch.conftest import CONVERT, ROOT, run_cli

TOL_DEG = 0.01


# --------------------------------------------------------------------------- helpers

#: The default body (``body.default_offsets``) puts the upper-arm origin 0.028·h above the shoulder origin,
#: so the shoulder bone is 14.3° off ``body.TPOSE_DIRECTIONS`` and the reader defines the shoulders'
#: identity along the bone: they come back rotated by that constant (docs/batch.md, "BVH files").
DEFAULT_BODY_GAP = ("RightShoulder", "LeftShoulder")


def read_back(path: Path, tmp: Path, names=None):
    """Read an exported BVH through the reader's user-mapping-file path (MVN names: no convention yet)."""
    from addon.core.readers import read_take

    mapping = tmp / "mapping.json"
    mapping.write_text(json.dumps(bvh_writer.readback_mapping(names)))
    return read_take(path, mapping=mapping)  # units from the leg length: m (convert's default) or cm (the writer's)


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(rot.angle_between(a, b))


def no_temp_files(d: Path) -> list[Path]:
    return [p for p in d.rglob("*") if ".tmp" in p.name]


def strip_times(report: dict) -> dict:
    r = json.loads(json.dumps(report))
    r.pop("seconds", None)
    for t in r["takes"]:
        t.pop("seconds")
    return r


# --------------------------------------------------------------------------- in-process units

def test_script_args_blender_executable_and_module():
    blender = ["blender", "--background", "--python", "scripts/convert.py", "--", "a.csv", "--out", "x", "--", "b"]
    assert batch.script_args(blender, inside_blender=True) == ["a.csv", "--out", "x", "--", "b"]
    assert batch.script_args(["blender", "-b", "--python", "scripts/convert.py"], inside_blender=True) == []
    assert batch.script_args(["scripts/convert.py", "a.csv", "--out", "x"], inside_blender=False) == ["a.csv", "--out", "x"]


def test_pairing_naming_and_reference_rules(tmp_path):
    opts = batch.Options(out_dir=str(tmp_path / "out"))
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for f in ("a/walk.csv", "a/walk_reference.bvh", "a/run.csv", "a/run.bvh", "a/jump.bvh", "b/jump.bvh", "b/solo.csv"):
        (tmp_path / f).write_text("")
    jobs = batch.plan_jobs([tmp_path], opts)
    by = {Path(j.path).relative_to(tmp_path).as_posix(): j for j in jobs}
    assert sorted(by) == ["a/jump.bvh", "a/run.csv", "a/walk.csv", "b/jump.bvh", "b/solo.csv"]  # references consumed
    assert Path(by["a/walk.csv"].reference).name == "walk_reference.bvh"
    assert Path(by["a/run.csv"].reference).name == "run.bvh"  # <take>.bvh wins over <take>_reference.*
    assert by["b/solo.csv"].reference is None
    assert {by["a/jump.bvh"].name, by["b/jump.bvh"].name} == {"a_jump", "b_jump"}
    with pytest.raises(ValueError, match="exactly one CSV"):
        batch.plan_jobs([tmp_path], opts, reference=tmp_path / "a" / "jump.bvh")
    one = batch.plan_jobs([tmp_path / "b" / "solo.csv"], opts, reference=tmp_path / "a" / "jump.bvh")
    assert Path(one[0].reference).name == "jump.bvh"
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "walk.bvh").write_text("")  # an earlier run's output is not an input
    assert len(batch.plan_jobs([tmp_path], opts)) == len(jobs)
    with pytest.raises(FileNotFoundError, match="nope"):
        batch.plan_jobs([tmp_path / "nope"], opts)


def test_reports_say_no_reference_and_list_failures(tmp_path):
    opts = batch.Options(out_dir=str(tmp_path))
    ok = batch.Result("a", "a.csv", None, True, frames=10, duration_s=10 / 60, fps=60.0, mode="rts", strength=0.3)
    scored = batch.Result("b", "b.bvh", "b.bvh", True, frames=5, fps=60.0, metrics={"knee_error_m": 0.1, "lag_frames": 0})
    bad = batch.Result("c", "c.bvh", None, False, error="c.bvh, line 9: the file is truncated")
    j, c = batch.write_reports(tmp_path, [ok, scored, bad], opts)
    rep = json.loads(j.read_text())
    assert [t["status"] for t in rep["takes"]] == ["converted", "converted", "failed"]
    assert rep["takes"][0]["metrics"] == "no reference" and rep["failed"] == 1
    rows = list(csv.DictReader(c.open()))
    assert rows[0]["reference"] == "no reference" and rows[0]["knee_error_m"] == ""
    assert rows[1]["knee_error_m"] == "0.1" and "truncated" in rows[2]["error"]
    assert batch.exit_code([ok, scored]) == 0 and batch.exit_code([ok, bad]) == 1
    assert no_temp_files(tmp_path) == []


def test_atomic_path_leaves_nothing_on_error(tmp_path):
    target = tmp_path / "x.bvh"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def _old_temp_names(path: Path) -> list[Path]:
    """The predictable names the writers used before (``.<stem>.<pid>.tmp<suffix>``, ``<name>.tmp``, ``<stem>.tmp.png``)."""
    import os

    return [path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}"), path.with_name(path.name + ".tmp"),
            path.with_name(path.stem + ".tmp.png")]


def test_temp_files_never_follow_a_planted_symlink(tmp_path, synthetic_walk):
    """Issue 17.9: a symlink planted at the temporary name in a shared output folder made the run overwrite
    its target. Every writer creates its temporary file exclusively (mkstemp), so the target is untouched."""
    from addon.core import report
    from addon.core.readers import write_sensor_csv
    from addon.core.writers import write_text_atomic, write_take_bvh

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "shared"
    out.mkdir()
    writers = {"report.json": lambda p: write_text_atomic(p, "{}"),
               "walk.bvh": lambda p: write_take_bvh(p, synthetic_walk.slice(0, 5)),
               "walk.csv": lambda p: write_sensor_csv(p, synthetic_walk.slice(0, 5))}
    if report.plots_available():
        writers["walk_knee_error.png"] = lambda p: report.knee_error_plot(p, 60.0, {"network": np.zeros(5)}, "t")
    for name, write in writers.items():
        for planted in _old_temp_names(out / name):
            if not planted.is_symlink():
                planted.symlink_to(victim)
        write(out / name)
        assert (out / name).is_file() and not (out / name).is_symlink(), name
    assert victim.read_text() == "precious"


def test_temp_names_are_new_files_and_outputs_keep_the_umask(tmp_path):
    import os
    import stat

    from addon.core.writers import temp_name, write_text_atomic

    tmp = temp_name(tmp_path / "a.json")
    assert tmp.is_file() and tmp.name.startswith(".a.") and tmp.name.endswith(".tmp.json")
    assert temp_name(tmp_path / "a.json") != tmp  # a new name each time, created exclusively
    mask = os.umask(0o022)
    os.umask(mask)
    p = write_text_atomic(tmp_path / "b.json", "{}")
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask


def test_a_long_stem_gets_a_short_temp_name(tmp_path):
    """Issue 17.14: a 240-byte stem failed only because of the temporary suffix (255-byte name limit)."""
    from addon.core.writers import write_text_atomic

    stem = "é" * 120  # 240 bytes in UTF-8
    p = write_text_atomic(tmp_path / f"{stem}.json", "{}")
    assert p.read_text() == "{}" and [q.name for q in tmp_path.iterdir()] == [f"{stem}.json"]


def test_crash_leftovers_and_hidden_files_are_not_takes(tmp_path):
    """Issue 17.14: ``.<stem>.<pid>.tmp.bvh`` left by a killed run was converted as a take by the next one."""
    from addon.core.readers.discover import collect_files

    for name in ("walk.bvh", ".walk.4242.tmp.bvh", ".walk.k2j3h4.tmp.bvh", "._walk.bvh", ".hidden/run.bvh"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("")
    assert [p.name for p in collect_files([tmp_path])] == ["walk.bvh"]
    assert collect_files([tmp_path / "._walk.bvh"]) == [tmp_path / "._walk.bvh"]  # named explicitly: tried


def test_a_file_reached_twice_is_one_take_and_the_batch_says_so(tmp_path, capsys):
    """A link to a take (or the take named twice) is converted once, under the file's own name, and said."""
    from addon.core.readers.discover import collect_files
    from scripts import convert

    takes = tmp_path / "takes"
    takes.mkdir()
    (takes / "walk.bvh").write_text("")
    (takes / "a_link.bvh").symlink_to(takes / "walk.bvh")  # sorts first: the file's own name must still win
    dups: list = []
    assert collect_files([takes, takes / "walk.bvh"], duplicates=dups) == [takes / "walk.bvh"]
    assert dups == [(takes / "a_link.bvh", takes / "walk.bvh")]
    _, _, jobs = convert.parse([str(takes), "--out", str(tmp_path / "out")])
    assert [j.name for j in jobs] == ["walk"]
    assert f"{takes / 'a_link.bvh'} is the same file as {takes / 'walk.bvh'}: converted once, as walk.bvh" \
        in capsys.readouterr().err


def test_bvh_writer_round_trip_synthetic(tmp_path, synthetic_walk):
    """Default body: positions exact; orientations exact except the two shoulders (known body-model gap)."""
    take = synthetic_walk
    path = bvh_writer.write_take_bvh(tmp_path / "walk.bvh", take)
    back = read_back(path, tmp_path)
    assert back.n_frames == take.n_frames and abs(back.fps - take.fps) < 1e-6
    p0 = body.forward_kinematics(take.segment_quats, take.offsets_m, take.root_pos_m)
    p1 = body.forward_kinematics(back.segment_quats, back.offsets_m, back.root_pos_m)
    assert np.abs(p0 - p1).max() < 1e-5
    keep = [i for i, s in enumerate(body.SEGMENTS) if s not in DEFAULT_BODY_GAP]
    assert angles_deg(back.segment_quats[:, keep], take.segment_quats[:, keep]).max() < TOL_DEG


def test_bvh_writer_round_trip_default_body_shoulders(tmp_path, synthetic_walk):
    back = read_back(bvh_writer.write_take_bvh(tmp_path / "walk.bvh", synthetic_walk), tmp_path)
    assert angles_deg(back.segment_quats, synthetic_walk.segment_quats).max() < TOL_DEG


def test_bvh_writer_bone_names_and_units(tmp_path, synthetic_walk):
    names_file = tmp_path / "names.json"
    names_file.write_text(json.dumps({"units": "m", "Pelvis": "hips", "LeftLowerLeg": "l_shin"}))
    names, units = bvh_writer.bone_names(names_file)
    assert names["Pelvis"] == "hips" and names["Head"] == "Head" and units == "m"
    path = bvh_writer.write_take_bvh(tmp_path / "w.bvh", synthetic_walk.slice(0, 10), names=names, units=units)
    text = path.read_text()
    assert "ROOT hips" in text and "JOINT l_shin" in text and "Frame Time: 0.016666666667" in text
    from addon.core.readers import read_take

    mapping = tmp_path / "m.json"
    mapping.write_text(json.dumps(bvh_writer.readback_mapping(names, units)))  # one file: names and units
    back = read_take(path, mapping=mapping)
    np.testing.assert_allclose(back.root_pos_m, synthetic_walk.root_pos_m[:10], atol=1e-6)
    names_file.write_text(json.dumps({"Pelvis": "same", "L5": "same"}))
    with pytest.raises(ValueError, match="used for both"):
        bvh_writer.bone_names(names_file)


def test_bad_arguments_in_process(tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("convert_cli", CONVERT)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    (tmp_path / "t.bvh").write_text("")
    out = tmp_path / "out"
    cases = [
        ([str(tmp_path / "t.bvh")], "--out"),                                       # --out is required
        ([str(tmp_path / "t.bvh"), "--out", str(out), "--jobs", "0"], "--jobs"),
        ([str(tmp_path / "t.bvh"), "--out", str(out), "--strength", "2"], "--strength"),
        ([str(tmp_path / "t.bvh"), "--out", str(out), "--smoothing", "wobble"], "--smoothing"),
        ([str(tmp_path / "missing.csv"), "--out", str(out)], "missing.csv"),
        ([str(tmp_path / "t.bvh"), "--out", str(out), "--model", str(tmp_path / "m.onnx")], "m.onnx"),
        ([str(tmp_path / "t.bvh"), "--out", str(tmp_path / "t.bvh")], "not a folder"),
        ([str(tmp_path / "t.bvh"), "--out", str(out), "--mapping", str(tmp_path / "map.json")], "--mapping"),
        ([str(tmp_path / "t.bvh"), "--out", str(out), "--units", "furlong"], "--units"),
    ]
    for argv, needle in cases:
        with pytest.raises(SystemExit) as exc:
            cli.parse(argv + (["--model", __file__] if "--model" not in argv else []))
        assert exc.value.code == 2, argv
        err = capsys.readouterr().err
        assert "usage: convert.py" in err and needle in err, (argv, err)


# --------------------------------------------------------------------------- the CLI

@pytest.fixture(scope="module")
def converted(tmp_path_factory, takes_dir, model_path):
    """The folder converted at --jobs 1 and at --jobs 2 (BVH, report, plots)."""
    runs = {}
    for jobs in (1, 2):
        out = tmp_path_factory.mktemp(f"out{jobs}")
        proc = run_cli(takes_dir, "--out", out, "--model", model_path, "--format", "bvh", "--report", "--plots",
                       "--jobs", jobs)
        runs[jobs] = (out, proc)
    return runs


def test_folder_with_a_corrupted_file(converted, takes_dir):
    out, proc = converted[1]
    assert proc.returncode == 1, proc.stderr
    assert "broken" in proc.stderr and "truncated" in proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("[")]
    assert len(lines) == 3 and all("frames" in ln and " s, " in ln for ln in lines)
    assert "converted 3 of 4 takes (1 failed)" in proc.stdout
    rep = json.loads((out / "report.json").read_text())
    by = {t["name"]: t for t in rep["takes"]}
    assert set(by) == {"broken", "real", "stroll", "walk"}  # walk_reference.bvh is walk.csv's reference
    assert by["broken"]["status"] == "failed" and "broken.bvh" in by["broken"]["error"]
    assert Path(by["walk"]["reference"]).name == "walk_reference.bvh"
    for name in ("real", "stroll", "walk"):
        t = by[name]
        assert t["status"] == "converted" and t["frames"] > 0 and t["metrics"]["knee_error_m"] > 0
        for f in ("blend", "bvh", "plot"):
            assert (out / t["outputs"][f]).is_file()
    assert not (out / "broken.blend").exists() and no_temp_files(out) == []
    rows = {r["name"]: r for r in csv.DictReader((out / "report.csv").open())}
    assert rows["broken"]["status"] == "failed" and float(rows["walk"]["knee_error_m"]) > 0


def test_two_jobs_equal_one(converted):
    (out1, p1), (out2, p2) = converted[1], converted[2]
    assert p1.returncode == p2.returncode == 1, (p1.stderr, p2.stderr)
    r1 = strip_times(json.loads((out1 / "report.json").read_text()))
    r2 = strip_times(json.loads((out2 / "report.json").read_text()))
    assert r1 == r2
    for name in ("real", "stroll", "walk"):
        assert (out1 / f"{name}.bvh").read_bytes() == (out2 / f"{name}.bvh").read_bytes()


def test_blend_files_open_with_armatures_keys_and_curves(converted):
    out, _ = converted[2]
    probe = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import bpy
from addon.blender import compat
res = {}
for path in sys.argv[2:]:
    bpy.ops.wm.open_mainfile(filepath=path)
    sc = bpy.context.scene
    arms = {o.name: o for o in bpy.data.objects if o.type == 'ARMATURE'}
    info = {"range": [sc.frame_start, sc.frame_end], "fps": sc.render.fps / sc.render.fps_base, "objects": {}}
    for name, o in arms.items():
        ch = compat.channels(o)
        fcs = list(ch.fcurves) if ch else []
        info["objects"][name] = {
            "bones": sorted(b.name for b in o.data.bones),
            "curves": sorted(f.data_path + "[%d]" % f.array_index for f in fcs),
            "keys": sorted({len(f.keyframe_points) for f in fcs}),
        }
    res[path] = info
print("JSON" + json.dumps(res))
"""
    blends = sorted(out.glob("*.blend"))
    proc = subprocess.run([sys.executable, "-c", probe, str(ROOT), *map(str, blends)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout.split("JSON", 1)[1])
    rep = {t["name"]: t for t in json.loads((out / "report.json").read_text())["takes"]}
    assert len(info) == 3
    for path, i in info.items():
        name = Path(path).stem
        frames = rep[name]["frames"]
        assert i["range"] == [1, frames] and abs(i["fps"] - 60.0) < 1e-6
        assert set(i["objects"]) == {name, name + "_reference"}
        est, ref = i["objects"][name], i["objects"][name + "_reference"]
        assert est["bones"] == sorted(body.SEGMENTS) == ref["bones"]
        assert est["keys"] == [frames] and ref["keys"] == [frames]
        assert '["knee_error_left"][0]' in est["curves"] and '["knee_error_right"][0]' in est["curves"]
        assert 'pose.bones["LeftLowerLeg"].rotation_quaternion[3]' in est["curves"]
        assert len(est["curves"]) == 23 * 4 + 3 + 2 + 2  # rotations, root location, knee errors, contacts
        assert '["contact_left"][0]' in est["curves"] and '["contact_right"][0]' in est["curves"]


def test_cli_bvh_round_trips_to_the_estimate(converted, takes_dir, model_path, tmp_path):
    """The CLI's BVH read back with the project's reader = the pipeline's estimate (segment orientations)."""
    from addon.core import pipeline
    from addon.core.network import Model
    from addon.core.readers import read_take

    out, _ = converted[1]
    model = Model.load(model_path)
    for name, take_file, ref_file in (("walk", "walk.csv", "walk_reference.bvh"), ("real", "real.bvh", None)):
        take = read_take(takes_dir / take_file)
        ref = read_take(takes_dir / ref_file) if ref_file else None
        est = pipeline.estimate(take, model, "rts", reference=ref)
        back = read_back(out / f"{name}.bvh", tmp_path)
        assert back.n_frames == est.n_frames
        p0 = body.forward_kinematics(est.quats, est.offsets_m, est.root_pos_m)
        p1 = body.forward_kinematics(back.segment_quats, back.offsets_m, back.root_pos_m)
        assert np.abs(p0 - p1).max() < 1e-4, name
        assert angles_deg(back.segment_quats, est.quats).max() < TOL_DEG, name  # all 23 segments


def test_bvh_round_trip_every_segment_on_a_real_take(tmp_path, shared_data):
    from addon.core.readers import read_take
    from tests.batch.conftest import REAL_TAKE

    take = read_take(shared_data / REAL_TAKE)
    back = read_back(bvh_writer.write_take_bvh(tmp_path / "r.bvh", take), tmp_path)
    assert angles_deg(back.segment_quats, take.segment_quats).max() < TOL_DEG


def test_inside_blender_argv_and_plots_without_matplotlib(tmp_path, takes_dir, model_path):
    """Simulates ``blender --background --python convert.py -- ARGS``: bpy loaded first, Blender's argv."""
    fake = tmp_path / "fake"
    (fake / "matplotlib").mkdir(parents=True)
    (fake / "matplotlib" / "__init__.py").write_text("raise ImportError('no matplotlib in this Blender')\n")
    out = tmp_path / "out"
    code = (
        "import sys, runpy\n"
        "fake, script, *rest = sys.argv[1:]\n"
        "sys.path.insert(0, fake)\n"
        "import bpy\n"
        "sys.argv = ['blender', '--background', '--python', script, '--', *rest]\n"
        "runpy.run_path(script, run_name='__main__')\n"
    )
    args = [takes_dir / "sub" / "stroll.bvh", "--out", out, "--model", model_path, "--plots", "--report"]
    proc = subprocess.run([sys.executable, "-c", code, str(fake), str(CONVERT), *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("matplotlib is not installed") == 1
    assert (out / "stroll.blend").is_file() and not list(out.glob("*.png"))
    assert "[1/1] stroll: 45 frames" in proc.stdout


def test_bad_arguments_exit_2_with_usage(tmp_path):
    proc = run_cli(tmp_path / "nothing_here.csv", "--out", tmp_path / "o")
    assert proc.returncode == 2
    assert proc.stderr.startswith("usage: convert.py") and "nothing_here.csv" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_sample_regenerates_byte_identically():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_sample", ROOT / "scripts" / "make_sample.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--check"]) == 0


def test_blender_executable_pool_worker(tmp_path, takes_dir, model_path):
    """The worker the pool uses inside the Blender executable (a child process per take), run with this Python."""
    opts = batch.Options(out_dir=str(tmp_path), model=str(model_path))
    job = batch.plan_jobs([takes_dir / "sub" / "stroll.bvh"], opts)[0]
    r = batch.subprocess_worker([sys.executable, str(CONVERT)], job)
    assert r.ok, r.error
    assert r.frames == 45 and (tmp_path / "stroll.blend").is_file()
    bad = batch.subprocess_worker([sys.executable, str(CONVERT)], batch.Job("broken", str(takes_dir / "broken.bvh"),
                                                                            None, opts))
    assert not bad.ok and "broken.bvh" in bad.error


def test_core_batch_and_writers_never_import_bpy():
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import addon.batch, addon.core.writers; "
            "import scripts.bench.batch_bench; assert 'bpy' not in sys.modules")
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_reader_and_resampling_notes_reach_the_report(tmp_path, model_path):
    """Issue 17.12/13: what the reader or the resampling noted (here a 2 s gap, not interpolated) is in the
    take's report entry, not only in the log."""
    from tests.core.test_readers_sensor_csv import gap_csv

    opts = batch.Options(out_dir=str(tmp_path / "out"), model=str(model_path))
    Path(opts.out_dir).mkdir()
    job = batch.plan_jobs([gap_csv(tmp_path)], opts)[0]
    r = batch.subprocess_worker([sys.executable, str(CONVERT)], job)
    assert r.ok, r.error
    assert any("not interpolated" in n for n in r.notes), r.notes
    batch.write_reports(opts.out_dir, [r], opts)
    rep = json.loads((Path(opts.out_dir) / "report.json").read_text())
    assert any("not interpolated" in n for n in rep["takes"][0]["notes"])


def test_root_modes_from_the_cli(tmp_path, synthetic_walk, model_path):
    """--root contacts gives a CSV take root travel in its BVH; --root reference without a reference
    fails that take, saying why; the report carries the ground metrics where a reference exists."""
    from addon.core.readers import read_take, write_sensor_csv

    csv = tmp_path / "walk.csv"
    write_sensor_csv(csv, synthetic_walk)
    out = tmp_path / "contacts"
    proc = run_cli(csv, "--out", out, "--format", "bvh", "--model", model_path, "--report")
    assert proc.returncode == 0, proc.stderr
    back = read_take(out / "walk.bvh")
    assert np.linalg.norm(np.diff(back.root_pos_m[:, :2], axis=0), axis=1).sum() > 0.5  # 1.5 s of walking
    report = json.loads((out / "report.json").read_text())
    assert report["options"]["root"] == "contacts"
    proc = run_cli(csv, "--out", tmp_path / "ref", "--model", model_path, "--root", "reference", "--report")
    assert proc.returncode == 1
    failed = json.loads((tmp_path / "ref" / "report.json").read_text())["takes"][0]
    assert failed["status"] == "failed" and "root 'reference'" in failed["error"]
    bvh = tmp_path / "walk_full.bvh"
    bvh_writer.write_take_bvh(bvh, synthetic_walk)
    proc = run_cli(bvh, "--out", tmp_path / "full", "--model", model_path, "--report")
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "full" / "report.json").read_text())["takes"][0]["metrics"]
    assert {"foot_skate_m_s", "root_drift_m_per_m", "floor_penetration_m"} <= set(m) and m["floor_penetration_m"] < 1e-12


def _cli():
    import importlib.util

    spec = importlib.util.spec_from_file_location("convert_cli", CONVERT)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    return cli


@pytest.mark.parametrize("where", ["below_a_file", "uncreatable", "read_only"])
def test_an_unusable_output_folder_is_a_usage_error_up_front(tmp_path, capsys, model_path, where):
    """Issue 17.11: a read-only output folder, one below a file or one that cannot be created converted
    everything, then crashed with a traceback and exit 1."""
    import os

    (tmp_path / "t.bvh").write_text("")
    if where == "below_a_file":
        out = tmp_path / "t.bvh" / "out"
    elif where == "uncreatable":
        out = Path("/proc/sparsepose-out")
    elif os.geteuid() == 0:  # root writes into a chmod 555 folder: use one no one can write into
        out = Path("/proc/self")
    else:
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o555)
    with pytest.raises(SystemExit) as exc:
        _cli().parse([str(tmp_path / "t.bvh"), "--out", str(out), "--model", str(model_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "usage: convert.py" in err and "--out" in err and "cannot" in err, err


def test_a_non_utf8_file_name_reaches_the_reports(tmp_path, model_path, synthetic_walk):
    """Issue 17.11: a take whose file name is not UTF-8 crashed the progress line and report.csv."""
    import os

    from addon.core.writers import write_take_bvh
    from addon.core.writers.bvh import XSENS_BVH_NAMES

    takes = tmp_path / "takes"
    takes.mkdir()
    write_take_bvh(os.fsdecode(os.fsencode(str(takes)) + b"/caf\xe9.bvh"), synthetic_walk.slice(0, 30),
                   names=XSENS_BVH_NAMES)
    out = tmp_path / "out"
    proc = run_cli(takes, "--out", out, "--model", model_path, "--report", env={"PYTHONIOENCODING": "utf-8"})
    assert proc.returncode == 0, proc.stderr
    assert "caf" in proc.stdout and "Traceback" not in proc.stderr
    rows = list(csv.DictReader((out / "report.csv").open(encoding="utf-8")))
    assert rows[0]["status"] == "converted" and rows[0]["name"] == "caf\ufffd"
    rep = json.loads((out / "report.json").read_text())
    assert os.fsencode(rep["takes"][0]["source"]).endswith(b"/caf\xe9.bvh")  # the exact name, in JSON
