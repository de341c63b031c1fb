"""Make the phantom study and the run behind docs/img/model-tab.png and docs/img/guide-view.png, then take them.

    python bench/model_tab_screenshots.py --study /tmp/model-tab-study [--out docs/img]

Four simulated subjects of 40 s at 4 fps (96 x 96), labelled by three simulated sonographers
and merged, plus one imported recording nobody labelled; one Net4 run on the small backbone
(64 px, 4 warm-start + 8 joint epochs, SIM-04 held out). The screenshots are the real app's
(`usdemo gui --tab model|guide --screenshot`). About 12 minutes on a busy 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from _common import ROOT, git_commit

sys.path.insert(0, str(ROOT / "tests" / "gui" / "model"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", required=True, help="folder for the study (must not exist yet)")
    p.add_argument("--out", default=str(ROOT / "docs" / "img"), help="folder for the two PNGs (default docs/img)")
    p.add_argument("--json", help="write what was made (commit, study, run metrics) here")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    from phantom_study import make_study

    from usdemo.jobs import run_to_end
    from usdemo.model import TrainConfig
    from usdemo.model.runs import train_job

    study = make_study(Path(args.study), subjects=(1, 2, 3, 4), seconds=40.0, size=(96, 96), fps=4.0)
    data = [str(p) for p in study.recordings() if p.name.startswith("SIM")]
    cfg = TrainConfig(data=data, out=str(study.runs_dir / "net4-small-64"), backbone="small", image_size=64, epochs=8,
                      warm_start_epochs=4, batch_size=20, tensorboard=False, num_workers=0, val_subject="SIM-04")
    result = run_to_end(train_job(cfg))
    shots = {}
    for tab, name in (("model", "model-tab.png"), ("guide", "guide-view.png")):
        shots[tab] = str(Path(args.out) / name)
        subprocess.run([sys.executable, "-m", "usdemo", "gui", "--study", str(study.root), "--tab", tab,
                        "--screenshot", shots[tab], "--wait", "1"], check=True)
    commit = git_commit()["commit"]
    made = {"commit": commit, "study": str(study.root), "config": cfg.to_dict(), "report": result.report, "screenshots": shots}
    print(f"{'what':<28}value")
    print(f"{'validation accuracy':<28}{result.report.get('accuracy', float('nan')):.3f}")
    print(f"{'validation ROC-AUC':<28}{result.report.get('roc_auc') or float('nan'):.3f}")
    for tab, path in shots.items():
        print(f"{tab + ' screenshot':<28}{path}")
    if args.json:
        from usdemo.model.metrics import jsonable

        Path(args.json).write_text(json.dumps(jsonable(made), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
