"""The command line's progress display: ``ProgressEvent``s drawn as tqdm bars on stderr.

Only the CLI creates one. It draws nothing when stderr is not a terminal or with ``--quiet``,
so logs and pipes get the printed results alone. One bar per stage, each left as one line when
done (decomposition, the Warp kernels' compile, validation with grasps decided, the ranking's
trials decided over all its rounds, a sweep's parts): a report that a finished stage is
finished draws nothing more. A stage without steps of its own (a kernel compile) shows its
running time, refreshed by a timer thread, and CoACD what it told of its search.
"""

from __future__ import annotations

import sys
import threading

from tqdm import tqdm

_TITLES = {"decompose": "convex decomposition (CoACD)", "compile": "compiling the kernels",
           "validate": "validating", "trials": "ranking: trials", "part": "parts"}
_UNITS = {"validate": "grasps", "trials": "trials"}  # what a stepping stage counts
_REFRESH_S = 0.5


def _validate_format(decided: int, total, unit: str = "grasps") -> str:
    """A stepping stage's bar: the share of the simulated work, the grasps (or trials)
    decided, time, rate."""
    return ("{desc}: {percentage:3.0f}%|{bar}| " + f"{decided}/{total} {unit} decided"
            + " [{elapsed}<{remaining}, {rate_fmt}]")


class ProgressDisplay:
    """A ``progress`` callback that draws on ``stream`` (default stderr).

    Parameters
    ----------
    quiet : bool
        Draw nothing.
    stream : file, optional
        Where to draw; nothing is drawn unless it is a terminal.
    """

    def __init__(self, quiet: bool = False, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = not quiet and bool(isatty and isatty())
        self.prefix = ""
        self._bar = None
        self._stage = None
        self._label = ""
        self._finished = None  # (prefix, stage, label) of the last stage that finished
        self._before = 0  # the ranking's trials of its earlier rounds
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def __call__(self, ev) -> None:
        if not self.enabled:
            return
        with self._lock:
            complete = ev.total is not None and ev.done >= ev.total
            if complete and self._finished == (self.prefix, ev.stage, ev.label):
                return  # that stage's bar is drawn and closed already
            if ev.stage == "trials" and self._stage == "trials" and ev.label != self._label:
                self._next_round(ev)  # the ranking's next round: the same bar goes on
            elif (ev.stage != self._stage or self._bar is None
                    or (ev.stage in _UNITS and ev.label != self._label)):
                self._open(ev)
            self._update(ev)
            if complete and ev.stage not in _UNITS:
                self._finished = (self.prefix, ev.stage, ev.label)
                self._close()

    def _next_round(self, ev) -> None:
        """The ranking's next round (``ev``: its first report): its trials join the bar's."""
        bar = self._bar
        self._before = bar.total
        self._label = ev.label
        bar.total = self._before + (ev.total or 0)
        bar.set_description_str(self.prefix + f"{_TITLES['trials']} ({ev.label})",
                                refresh=False)

    def _open(self, ev) -> None:
        self._close()
        self._stage, self._label = ev.stage, ev.label
        self._finished, self._before = None, 0
        desc = self.prefix + _TITLES.get(ev.stage, ev.stage)
        if ev.label and ev.stage in _UNITS:
            desc += f" ({ev.label})"
        if ev.stage in _UNITS:
            unit = _UNITS[ev.stage]
            self._bar = tqdm(total=ev.total, desc=desc, unit=" " + unit, file=self.stream,
                             bar_format=_validate_format(0, ev.total, unit), leave=True,
                             dynamic_ncols=True)
        elif ev.stage == "part":
            self._bar = tqdm(total=ev.total, desc=desc, unit="part", file=self.stream,
                             leave=True, dynamic_ncols=True)
        else:  # one long call: show how long it has run
            self._bar = tqdm(total=None, desc=desc, file=self.stream, leave=True,
                             bar_format="{desc}: {elapsed}{postfix}")
            self._start_timer()

    def _update(self, ev) -> None:
        bar = self._bar
        if ev.stage in _UNITS:
            work = ev.fraction if ev.fraction is not None else ev.done / max(ev.total or 1, 1)
            total = ev.total or 0
            bar.n = self._before + min(int(round(work * total)), total)
            bar.bar_format = _validate_format(self._before + ev.done, bar.total,
                                              _UNITS[ev.stage])
            bar.refresh()
            if ev.total is not None and ev.done >= ev.total:
                self._finished = (self.prefix, ev.stage, ev.label)
                if ev.stage != "trials":  # the ranking's next round may follow
                    self._close()
        elif ev.stage == "part":
            bar.n = ev.done
            if ev.label:
                bar.set_postfix_str(ev.label, refresh=False)
            bar.refresh()
        elif ev.label:
            bar.set_postfix_str(ev.label)

    def _start_timer(self) -> None:
        stop = self._stop = threading.Event()  # each timer its own flag
        bar = self._bar

        def tick():
            while not stop.wait(_REFRESH_S):
                with self._lock:
                    if not stop.is_set():
                        bar.refresh()

        threading.Thread(target=tick, daemon=True).start()

    def _close(self) -> None:
        self._stop.set()  # the timer, waiting for the lock held here, then stops
        if self._bar is not None:
            self._bar.close()
        self._bar, self._stage, self._before = None, None, 0

    def close(self) -> None:
        """Close the open bar, if any."""
        with self._lock:
            self._close()
