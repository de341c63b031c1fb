"""The user guide's screenshots, taken from the real app on a small simulated study.

    python bench/screenshots.py                    # writes docs/img/guide-*.png
    python bench/screenshots.py --out /tmp/shots --keep-study /tmp/study

Builds a study the way its users would (usdemo simulate, labels simulate/merge, import
dicom of pydicom's example cine, import bag of an MCAP export), then runs
``usdemo gui --screenshot FILE --tab TAB --study DIR`` for each step of
docs/user-guide.md. Writes ``guide-screenshots.json`` beside the pictures: the git
commit, the commands and the inputs, so a picture can be traced and regenerated after
the GUI changes. Needs the ``interop`` extra (pydicom, rosbags, mcap).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, commit_label


def _usdemo(args: list[str], log: list) -> str:
    cmd = [sys.executable, "-m", "usdemo", *args]
    t = time.monotonic()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env={**os.environ, "QT_QPA_PLATFORM": "offscreen"})
    log.append({"command": "usdemo " + " ".join(args), "seconds": round(time.monotonic() - t, 1), "exit": done.returncode})
    if done.returncode != 0:
        raise SystemExit(f"screenshots: `usdemo {' '.join(args)}` failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    return done.stdout


def build_studies(work: Path, log: list) -> dict[str, Path]:
    """A clinic study (two simulated subjects, labelled) and a research study (imported cine and bag)."""
    from pydicom import examples

    clinic, research = work / "clinic-study", work / "research-study"
    recs = []
    for k in (1, 2):
        path = clinic / "recordings" / f"SIM-{k:02d}_demo.h5"
        path.parent.mkdir(parents=True, exist_ok=True)
        _usdemo(["simulate", str(path), "--subject", str(k), "--seconds", "8", "--size", "320x240", "--seed", str(k)], log)
        recs.append(str(path))
    for rec in recs:
        _usdemo(["labels", "simulate", rec, "--annotators", "3", "--study", str(clinic)], log)
    _usdemo(["labels", "merge", *recs, "--study", str(clinic)], log)
    (research / "recordings").mkdir(parents=True, exist_ok=True)
    _usdemo(["import", "dicom", str(examples.get_path("ybr_color")), str(research / "recordings" / "S90_cine.h5"),
             "--subject", "S90"], log)
    mcap = work / "from-another-lab.mcap"
    _usdemo(["export", "mcap", recs[0], str(mcap)], log)
    _usdemo(["import", "bag", str(mcap), str(research / "recordings" / "S91_bag.h5"), "--subject", "S91",
             "--video-topic", "/usdemo/image/compressed", "--imu-topic", "/usdemo/imu", "--ft-topic", "/usdemo/wrench"], log)
    # The simulated rig at 30 fps, so a busy machine taking the picture shows the rig as a clinic sees it.
    rig = work / "sim-rig.toml"
    rig.write_text('[video]\ndriver = "sim"\nwidth = 640\nheight = 480\nfps = 30\n[imu]\ndriver = "sim"\n'
                   '[ft]\ndriver = "sim"\n[simulation]\nsubject = 1\n', encoding="utf-8")
    return {"clinic": clinic, "research": research, "rig": rig}


def annotate_shot(study_dir: str, out: str, annotator: str, frame: int, review: bool) -> int:
    """(Run in its own process.) The Annotate tab with ``annotator`` at ``frame``, optionally in review mode."""
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from usdemo.gui.main_window import MainWindow
    from usdemo.study import Study

    app = QApplication.instance() or QApplication(["usdemo"])
    from usdemo.gui.app import collect_in_gui_thread
    collector = collect_in_gui_thread()  # noqa: F841  (the cyclic GC only in the GUI thread, as in the app)
    study = Study.open(study_dir, create=False)
    window = MainWindow(study, None, autostart=False)
    window.show_tab("annotate")
    window.resize(1280, 800)
    window.show()
    tab = window.annotate

    def settle(condition, limit_s=20.0) -> None:
        t_end = time.monotonic() + limit_s
        while not condition() and time.monotonic() < t_end:
            loop = QEventLoop()
            QTimer.singleShot(50, loop.quit)
            loop.exec()

    if not tab.open_recording(sorted(study.recordings())[0]) or not tab.set_annotator(annotator):
        raise SystemExit("screenshots: the Annotate tab did not open the recording")
    tab.session.go_to(frame)
    # Review mode asks whether to end blind labelling; the annotator answers yes.
    tab.ask = lambda question: True
    if review and not tab.set_review_mode(True):
        raise SystemExit("screenshots: review mode did not open")
    settle(lambda: tab.displayed == tab._wanted == frame)
    settle(lambda: False, 1.0)  # let the plots and timeline paint
    ok = window.grab().save(out)
    window.acquire.session.shutdown()
    window.close()
    app.quit()
    return 0 if ok else 1


def _label_as(recording: Path, study: Path, name: str, runs) -> None:
    """What an annotator's key presses leave in the label store, for the labelling picture."""
    from usdemo.annotate import LabelStore, RecordingRef

    ref = RecordingRef.from_recording(recording)
    with LabelStore.for_study(study).open(ref, name) as labels:
        labels.set_runs(runs, source="keys")


SHOTS = [
    # (file, tab, study key, seconds of live view, the step of docs/user-guide.md it shows)
    ("guide-record.png", "acquire", "clinic", 3.0, "sonographer: the Acquire tab with the rig live"),
    ("guide-import.png", "annotate", "research", 2.0, "researcher: an imported recording opened in the Annotate tab"),
]
# (file, annotator, frame, review mode, what it shows): the Annotate tab driven as a user would
ANNOTATE_SHOTS = [
    ("guide-label.png", "dana", 130, False, "annotator: labelling with the keys (good 1, unacceptable 0)"),
    ("guide-review.png", "dana", 130, True, "annotator: review mode, everyone's labels and the disagreements"),
]


def main() -> int:
    if len(sys.argv) == 7 and sys.argv[1] == "--annotate-shot":
        study, out, annotator, frame, mode = sys.argv[2:]
        return annotate_shot(study, out, annotator, int(frame), mode == "review")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img", help="folder for the PNGs (default docs/img)")
    parser.add_argument("--keep-study", type=Path, help="build the studies here and keep them (default: a temporary folder)")
    args = parser.parse_args()
    commit = commit_label()  # before the pictures are rewritten (they are tracked files)
    args.out.mkdir(parents=True, exist_ok=True)
    log: list = []
    work = args.keep_study or Path(tempfile.mkdtemp(prefix="usdemo-shots-"))
    studies = build_studies(work, log)
    written = []
    for name, tab, key, wait, what in SHOTS:
        target = args.out / name
        if target.exists():
            target.unlink()  # a screenshot is regenerated, unlike a recording
        rig = ["--rig", str(studies["rig"])] if tab == "acquire" else []
        _usdemo(["gui", "--screenshot", str(target), "--tab", tab, "--study", str(studies[key]), "--wait", str(wait), *rig], log)
        written.append({"file": name, "tab": tab, "study": key, "shows": what})
        print(f"{name:<22} {tab:<9} {what}")
    first = sorted((studies["clinic"] / "recordings").glob("*.h5"))[0]
    _label_as(first, studies["clinic"], "dana", [(40, 120, 1), (120, 150, 0), (150, 200, 1)])
    log.append({"command": f"labels by 'dana' on {first.name}: frames 40-119 good, 120-149 unacceptable, 150-199 good"})
    for name, annotator, frame, review, what in ANNOTATE_SHOTS:
        target = args.out / name
        if target.exists():
            target.unlink()
        cmd = [sys.executable, __file__, "--annotate-shot", str(studies["clinic"]), str(target), annotator, str(frame),
               "review" if review else "label"]
        try:
            done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
        except subprocess.TimeoutExpired:
            raise SystemExit(f"screenshots: {name} did not finish in 180 s (a dialog waiting for an answer?)") from None
        log.append({"command": f"annotate tab: {annotator} at frame {frame}"
                               f"{', review mode (asked to end blind labelling: yes)' if review else ''}",
                    "exit": done.returncode})
        if done.returncode != 0 or not target.exists():
            raise SystemExit(f"screenshots: {name} failed: {done.stderr.strip()[-400:]}")
        written.append({"file": name, "tab": "annotate", "study": "clinic", "shows": what})
        print(f"{name:<22} {'annotate':<9} {what}")
    manifest = {
        "commit": commit,
        "made_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "python": sys.version.split()[0],
        "screenshots": written,
        "commands": log,
        "inputs": {"dicom": "pydicom.examples ybr_color (examples_ybr_color.dcm)", "simulated_subjects": [1, 2]},
    }
    (args.out / "guide-screenshots.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {len(written)} screenshots and guide-screenshots.json to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
