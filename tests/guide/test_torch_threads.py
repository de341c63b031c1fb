"""One torch thread policy for guidance, in the command line and the window (usdemo.guide.threads)."""

import pytest
import torch

from usdemo.cli import main
from usdemo.guide.threads import apply_thread_policy, available_cores, guidance_threads


def test_the_rig_keeps_a_core_and_an_override_wins():
    cores = available_cores()
    assert guidance_threads() == cores
    assert guidance_threads(rig_running=True) == max(1, cores - 1)
    assert guidance_threads(3, rig_running=True) == 3


def test_apply_sets_intra_op_threads_and_one_inter_op_thread():
    before = torch.get_num_threads()
    try:
        assert apply_thread_policy(2) == 2 and torch.get_num_threads() == 2
        assert torch.get_num_interop_threads() >= 1  # 1 unless torch had already started its pool
    finally:
        torch.set_num_threads(before)


def test_usdemo_guide_takes_threads(tiny_run, capsys):
    rec = sorted((tiny_run.parent / "study").glob("*.h5"))[0]
    before = torch.get_num_threads()
    try:
        assert main(["guide", str(tiny_run / "best.pt"), str(rec), "--frames", "0", "--n", "20", "--threads", "2"]) == 0
        assert torch.get_num_threads() == 2
        assert main(["guide", str(tiny_run / "best.pt"), str(rec), "--frames", "0", "--n", "20"]) == 0
        assert torch.get_num_threads() == available_cores()
    finally:
        torch.set_num_threads(before)
    with pytest.raises(SystemExit, match="^2$"):  # argparse's usage error
        main(["guide", str(tiny_run / "best.pt"), str(rec), "--threads", "0"])
    assert "--threads: must be >= 1" in capsys.readouterr().err
