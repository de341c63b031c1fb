"""CSV per frame, the portable HDF5 copy, and the export family on the command line."""

import csv
import subprocess
import sys

import numpy as np

from usdemo.cli import main
from usdemo.recording import Recording


def _rows(path):
    with open(path, encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def test_csv_has_time_pose_force_and_labels_per_frame(streams, tmp_path):
    from interop_data import write_recording

    from usdemo.annotate import LabelStore, RecordingRef, merge_and_save, open_labels

    labelled = tmp_path / "scan.h5"
    write_recording(labelled, streams)
    for name, runs in (("ann", [(0, 10, 1), (10, 15, 0)]), ("bea", [(0, 3, 0)])):
        with open_labels(labelled, name) as labels:
            labels.set_runs(runs, source="test")
    merge_and_save([(RecordingRef.from_recording(labelled), LabelStore.for_recording(labelled))])
    out = tmp_path / "csv"
    assert main(["export", "csv", str(labelled), str(out)]) == 0
    rows = _rows(out / "frames.csv")
    with Recording.open(labelled) as rec:
        fs = rec.frame_samples()
        assert len(rows) == rec.n_frames
        assert [float(r["t_s"]) for r in rows] == [round(t * 1e-9, 9) for t in fs.t_ns]
        i = int(np.flatnonzero(fs.valid)[0])
        assert np.allclose([float(rows[i][k]) for k in ("qw", "qx", "qy", "qz")], fs.quat[i], atol=1e-8)
        assert np.allclose([float(rows[i][k]) for k in ("fx", "fy", "fz", "tx", "ty", "tz")], fs.wrench[i], atol=1e-8)
        bad = int(np.flatnonzero(~fs.pose_valid)[0])
        assert rows[bad]["qw"] == "" and rows[bad]["pose_valid"] == "0"
        assert rows[0]["utc"].startswith("2023-11-14T22:13:20.")
    assert [r["label_ann"] for r in rows[8:12]] == ["1", "1", "0", "0"]
    assert [r["label_bea"] for r in rows[:4]] == ["0", "0", "0", ""]
    assert {r["merged"] for r in rows} <= {"1", "0", "-1"}
    events = _rows(out / "events.csv")
    assert events[0]["kind"] == "start"
    assert main(["export", "csv", str(labelled), str(out)]) == 2  # never overwritten


def test_portable_copy_opens_without_hdf5plugin(recording, tmp_path, capsys):
    out = tmp_path / "portable.h5"
    assert main(["export", "h5", str(recording), str(out), "--portable"]) == 0
    assert "video filter gzip-1" in capsys.readouterr().out
    script = ("import h5py, sys\n"
              "f = h5py.File(sys.argv[1], 'r')\n"
              "assert 'hdf5plugin' not in sys.modules\n"
              "print(f['video/frames'][3].sum(), f['video/frames'].compression)\n")
    plain = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True, check=True)
    with Recording.open(recording) as rec:
        assert plain.stdout.split() == [str(int(rec.frame(3).sum())), "gzip"]
    raw = subprocess.run([sys.executable, "-c", script, str(recording)], capture_output=True, text=True)
    assert raw.returncode != 0  # the lz4 original needs the plugin: what the copy is for
    assert main(["info", str(out)]) == 0
    assert "gzip (deflate) is built into every HDF5" in capsys.readouterr().out


def test_old_export_form_still_writes_onnx_and_says_what_it_is(monkeypatch, tmp_path, capsys):
    import usdemo.commands.model as model_commands

    seen = {}
    monkeypatch.setattr(model_commands, "export", lambda args: seen.update(vars(args)) or 0)
    assert main(["export", "run/best.pt", str(tmp_path / "m.onnx")]) == 0
    assert "is now `usdemo export onnx CKPT MODEL.onnx`" in capsys.readouterr().err
    assert seen["checkpoint"] == "run/best.pt" and seen["export_format"] == "onnx" and seen["opset"] == 17
    assert main(["export", "onnx", "run/best.pt", str(tmp_path / "m.onnx"), "--opset", "12"]) == 0
    assert seen["opset"] == 12 and "is now" not in capsys.readouterr().err


def test_a_study_folder_that_is_not_there_is_an_error_and_nothing_is_written(labelled, tmp_path, capsys):
    missing = tmp_path / "no_such_study"
    for fmt, out in (("csv", tmp_path / "csv"), ("mcap", tmp_path / "scan.mcap")):
        assert main(["export", fmt, str(labelled), str(out), "--study", str(missing)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "no_such_study: no such folder" in err, err
        assert not out.exists()
        assert not [p for p in tmp_path.iterdir() if p.name != "no_such_study" and p.name.startswith(".")]
