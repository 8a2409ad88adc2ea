"""
The scalars of a run's tensorboard log, over every process that trained it.

grid_point writes one event file per process. A run resumed from a checkpoint has two or more: the stopped
process's, which may go on past the checkpoint (it trained until it was killed), and the resumed one's, from
the checkpoint on. Read together, the steps in between would appear twice, with the values of two trainings;
:func:`run_scalars` keeps the later process's from the step it began at on.
"""

from collections.abc import Iterable
from pathlib import Path


def run_scalars(tb: Path, keys: Iterable[str]) -> dict[str, dict[int, float]]:
    """
    ``{key: {step: value}}`` of ``keys`` over the event files under ``tb`` (a run's ``tb`` folder), the processes
    taken in the order they started (the first logged scalar's wall time): each one's values replace what the
    earlier ones logged from its first step on. A key that no file logs is left out. Needs ``tensorboard``.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    keys = tuple(keys)
    logs = []
    for path in sorted(tb.rglob("events.out.tfevents.*")):
        accumulator = EventAccumulator(str(path), size_guidance={"scalars": 0})
        accumulator.Reload()
        tags = accumulator.Tags()["scalars"]
        events = {key: accumulator.Scalars(key) for key in keys if key in tags}  # a listed tag has events
        if events:
            logs.append((min(scalars[0].wall_time for scalars in events.values()), events))
    series: dict[str, dict[int, float]] = {}
    for _, events in sorted(logs, key=lambda log: log[0]):
        for key, scalars in events.items():
            kept = {step: value for step, value in series.get(key, {}).items() if step < scalars[0].step}
            series[key] = kept | {event.step: event.value for event in scalars}
    return series
