"""Make the phantom study, the run and the ablation behind the Model tab's pictures, then take them.

    python bench/model_tab_screenshots.py --study /tmp/model-tab-study [--out docs/img] [--quick]

Four simulated subjects of 40 s at 4 fps (96 x 96), labelled by three simulated sonographers
and merged, plus one imported recording nobody labelled; one Net4 run on the small backbone
(64 px, 4 warm-start + 8 joint epochs, SIM-04 held out), evaluated once on SIM-04; one
ablation (3 folds by subject, Net1-Net4 at 32 px, 2 epochs each). The screenshots are the
real app's (`usdemo gui --tab model|runs|ablation|guide --screenshot`): docs/img/model-tab.png,
runs-view.png, ablation-view.png and guide-view.png. About 15 minutes on a busy 2-core
machine; --quick (20 s subjects, 2 + 4 epochs) about 4.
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
    p.add_argument("--quick", action="store_true", help="shorter subjects and fewer epochs (pictures of the views, not of a good model)")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    from phantom_study import make_study

    from usdemo.jobs import run_to_end
    from usdemo.model import TrainConfig
    from usdemo.model.ablation import ablate
    from usdemo.model.runs import evaluation_job, train_job

    seconds, warm, epochs = (20.0, 2, 4) if args.quick else (40.0, 4, 8)
    study = make_study(Path(args.study), subjects=(1, 2, 3, 4), seconds=seconds, size=(96, 96), fps=4.0)
    data = [str(p) for p in study.recordings() if p.name.startswith("SIM")]
    cfg = TrainConfig(data=data, out=str(study.runs_dir / "net4-small-64"), backbone="small", image_size=64,
                      epochs=epochs, warm_start_epochs=warm, batch_size=20, tensorboard=False, num_workers=0,
                      val_subject="SIM-04")
    result = run_to_end(train_job(cfg))
    run_to_end(evaluation_job(Path(cfg.out), [p for p in data if "SIM-04" in p]))  # the Runs view's ROC curve
    base = cfg.replace(out=str(study.runs_dir / "ablation-small-32"), image_size=32, epochs=2, warm_start_epochs=0,
                       variant="net4", val_subject=None)
    run_to_end(ablate(base, folds=3))
    shots = {}
    for tab, name in (("model", "model-tab.png"), ("runs", "runs-view.png"), ("ablation", "ablation-view.png"),
                      ("guide", "guide-view.png")):
        shots[tab] = str(Path(args.out) / name)
        subprocess.run([sys.executable, "-m", "usdemo", "gui", "--study", str(study.root), "--tab", tab,
                        "--screenshot", shots[tab], "--wait", "1"], check=True)
    commit = git_commit()["commit"]
    made = {"commit": commit, "command": " ".join(["python", "bench/model_tab_screenshots.py", *sys.argv[1:]]),
            "study": str(study.root), "config": cfg.to_dict(), "report": result.report, "screenshots": shots}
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
