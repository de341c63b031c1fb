"""The commands end to end: guide on a recording, guide-sets, live guidance on the simulated rig, bad input."""

import json
import threading

import pytest

from usdemo.cli import main


def _recording(tiny_run):
    return sorted((tiny_run.parent / "study").glob("*.h5"))[0]


def test_guide_on_a_recording_writes_the_documented_json(tiny_run, tmp_path, capsys):
    out = tmp_path / "g.json"
    rc = main(["guide", str(tiny_run / "best.pt"), str(_recording(tiny_run)), "--frames", "0:40:10", "--sampler", "paper",
               "--n", "50", "--json", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "frame 0: Q" in printed and "wrote" in printed
    doc = json.loads(out.read_text())
    assert [d["frame"] for d in doc["decisions"]] == [0, 10, 20]  # frame 30 lies in the fake's IMU gap
    assert doc["skipped_frames"] == [30]
    for d in doc["decisions"]:
        assert set(d["current"]) == set(d["proposed"]) == {"quat_wxyz", "wrench", "q"}
        assert d["sampler"] == "paper" and d["evaluations"] <= 51
        m = d["margin"]  # a model with dropout: the accept rule's margin, as the CLI line says it
        assert m["passes"] == 32 and m["move"] == d["accepted"] and f"over {m['passes']} dropout passes" in d["why"]
        assert set(d["turn"]) == {"tilt_deg", "toward", "pitch_deg", "roll_deg", "twist_deg", "total_deg"}
        assert d["advice"] in printed and d["why"] in printed
        assert (d["advice"] == "stay: no better pose within reach") == (not d["accepted"])


def test_guide_takes_the_margins_parameters(tiny_run, tmp_path, capsys):
    out = tmp_path / "g.json"
    rc = main(["guide", str(tiny_run / "best.pt"), str(_recording(tiny_run)), "--frames", "0", "--n", "30",
               "--margin-passes", "8", "--margin-confidence", "0.75", "--min-gain", "0", "--json", str(out)])
    assert rc == 0
    m = json.loads(out.read_text())["decisions"][0]["margin"]
    assert (m["passes"], m["confidence"], m["min_gain"]) == (8, 0.75, 0.0)
    with pytest.raises(SystemExit, match="2"):  # argparse's usage error
        main(["guide", str(tiny_run / "best.pt"), str(_recording(tiny_run)), "--margin-confidence", "1"])
    assert "--margin-confidence: must be in [0.5, 1.0), got 1" in capsys.readouterr().err


def test_guide_needs_a_recording_or_live(tiny_run, capsys):
    assert main(["guide", str(tiny_run / "best.pt")]) == 2
    assert "name a recording" in capsys.readouterr().err
    assert main(["guide", str(tiny_run / "best.pt"), str(_recording(tiny_run)), "--frames", "x:y"]) == 2
    assert "A:B:STEP" in capsys.readouterr().err


def test_guide_sets_remakes_the_sets(tiny_run, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    (run / "guide_sets.npz").unlink()
    assert main(["guide", str(run / "best.pt"), str(_recording(tiny_run)), "--sampler", "gmm"]) == 2
    assert f"usdemo guide-sets {run}" in capsys.readouterr().err
    assert main(["guide-sets", str(run)]) == 0
    assert "of s1, s2" in capsys.readouterr().out


def test_live_guidance_on_the_simulated_rig_sends_each_proposal(tiny_run):
    pyigtl = pytest.importorskip("pyigtl")
    from usdemo.guide import load_guide
    from usdemo.guide.igtl_out import STRING_DEVICE, ProposalSender
    from usdemo.guide.live import guide_live, rig_config
    from usdemo.jobs import run_to_end

    guide = load_guide(tiny_run / "best.pt", "cem", n=40)
    pause = threading.Event()
    received = []
    with ProposalSender(port=0) as sender:
        client = pyigtl.OpenIGTLinkClient(*sender.address)
        try:
            assert _wait(lambda: sender.clients == 1, pause)
            run = run_to_end(guide_live(guide, rig_config(video_size=(160, 120), demonstration_s=20.0), sender,
                                        decisions=2))
            last_q = run.decisions[-1].proposed.q

            def got_last():
                msg = client.wait_for_message(STRING_DEVICE, timeout=0.05)
                if msg is not None:
                    received.append(json.loads(msg.string))
                return bool(received) and received[-1]["q"] == pytest.approx(last_q, abs=1e-6)

            assert _wait(got_last, pause)
        finally:
            client.stop()
    assert len(run.decisions) == 2 and run.sent == 2
    for d in run.decisions:  # a move presses with at least fz_min; a stay holds the probe as it is, lifted or not
        if d.accepted:
            assert d.proposed.wrench[2] >= 1.0
        else:
            assert d.proposed == d.current and d.advice == "stay: no better pose within reach"


def _wait(condition, pause, timeout_s=10.0):
    for _ in range(int(timeout_s / 0.01)):
        if condition():
            return True
        pause.wait(0.01)
    return condition()


def test_the_live_loop_says_where_no_frames_came_from_and_stops_after_n_decisions(tiny_run):
    # One loop serves the command line and the Model tab: it waits for a frame with its pose
    # and force, stops after the decisions asked for, and names what gave nothing.
    import numpy as np

    from usdemo.errors import DeviceError
    from usdemo.guide import load_guide
    from usdemo.guide.live import guide_acquisition
    from usdemo.jobs import run_to_end

    class Roi:
        def apply(self, image):
            return image

    class Devices:  # an acquisition's reading side: frames 1..k, pose and force at each
        workers = {"video": None, "imu": None, "ft": None}
        roi = Roi()

        def __init__(self, frames):
            self.frames, self.k = frames, 0

        def latest(self, name):
            if not self.frames:
                return None
            self.k = min(self.k + 1, 1000)
            return self.k * 1_000_000, np.zeros((64, 64, 3), np.uint8)

        def preview(self, name):
            t = np.arange(0, 2_000_000_000, 5_000_000)
            values = np.tile([1.0, 0, 0, 0], (len(t), 1)) if name == "imu" else np.tile([0, 0, 5.0, 0, 0, 0], (len(t), 1))
            return t, values

    guide = load_guide(tiny_run / "best.pt", "uniform", n=20)
    run = run_to_end(guide_acquisition(guide, Devices(frames=True), decisions=3, max_rate_hz=1000.0))
    assert len(run.decisions) == 3 and [d.frame for d in run.decisions] == [0, 1, 2]
    with pytest.raises(DeviceError, match="within 0.05 s from the test rig"):
        run_to_end(guide_acquisition(guide, Devices(frames=False), startup_timeout_s=0.05, no_frames="the test rig"))


def test_a_frame_gets_the_same_proposal_whatever_frames_are_asked_with_it(tiny_run, tmp_path, capsys):
    alone, together = tmp_path / "alone.json", tmp_path / "together.json"
    rec = str(_recording(tiny_run))
    assert main(["guide", str(tiny_run / "best.pt"), rec, "--frames", "12", "--n", "40", "--seed", "3",
                 "--json", str(alone)]) == 0
    assert main(["guide", str(tiny_run / "best.pt"), rec, "--frames", "10:13:1", "--n", "40", "--seed", "3",
                 "--json", str(together)]) == 0
    capsys.readouterr()
    one = json.loads(alone.read_text())["decisions"][0]
    same = [d for d in json.loads(together.read_text())["decisions"] if d["frame"] == 12][0]
    for key in ("current", "proposed", "accepted", "evaluations"):
        assert same[key] == one[key]


def test_guide_eval_says_how_often_a_good_view_is_left_alone(tiny_run, tmp_path, capsys):
    out = tmp_path / "e.json"
    rc = main(["guide-eval", str(tiny_run / "best.pt"), "--subjects", "5", "--starts", "1", "--steps", "2",
               "--n", "20", "--good-starts", "2", "--json", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "on 2 probes already in a good view, one decision each:" in printed
    good = json.loads(out.read_text())["good_views"]
    assert len(good["starts"]) == 2 and {"stay", "random"} <= {g["method"] for g in good["summary"]}
