"""Progress events of long model jobs: the one job protocol of :mod:`usdemo.jobs`.

Training, evaluation and the ablation are jobs (generators of :class:`Progress`); the CLI
draws progress bars from them, the GUI runs them in a worker thread and redraws. The
last event is ``kind="done"`` (or ``"stopped"``) with the job's result attached.
"""

from usdemo.jobs import KINDS, Progress, run_to_end, should_stop

__all__ = ["KINDS", "Progress", "run_to_end", "should_stop"]
