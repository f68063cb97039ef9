"""Stop training on SIGINT / SIGTERM at a clean point, so that the run can be saved and resumed exactly.

Usage (what ``zoo train`` does)::

    with StopSignals() as signals:
        model.learn(n_steps, callback=StopTrainingOnSignal(signals))
    if signals.received is not None and remaining_timesteps(model) > 0:
        save_run_state(model, "run_state")
        sys.exit(signals.exit_status)

The first signal only asks the model to stop (:meth:`~sb3_rmarl.multi_agent.MultiAgentMixin.request_stop`):
``learn`` returns at the start of the next collection, never inside a step or an update. A second
signal gives the process back to the handlers it had before (Ctrl-C then raises ``KeyboardInterrupt``,
SIGTERM ends it at once); the last run state written stays valid, since run states are written atomically.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Context manager: while inside, SIGINT and SIGTERM set a flag (and tell listeners) instead of stopping.

    A signal the process ignores (``SIG_IGN``, e.g. SIGINT of a background job) stays ignored. The
    previous handlers come back on exit. Enter it in the main thread (Python's rule for handlers).

    :param signals: the signals to catch.
    """

    def __init__(self, signals: tuple[signal.Signals, ...] = STOP_SIGNALS):
        self.signals = tuple(signals)
        self.received: signal.Signals | None = None
        self._previous: dict[signal.Signals, Any] = {}
        self._listeners: list[Callable[[], None]] = []

    @property
    def exit_status(self) -> int:
        """The shell convention for a run ended by a signal: ``128 + signal number`` (130 SIGINT, 143 SIGTERM)."""
        if self.received is None:
            raise ValueError("no signal was received")
        return 128 + int(self.received)

    def add_listener(self, listener: Callable[[], None]) -> None:
        """Call ``listener()`` (from the signal handler: keep it to setting flags) on the first signal."""
        self._listeners.append(listener)
        if self.received is not None:
            listener()

    def remove_listener(self, listener: Callable[[], None]) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is not threading.main_thread():
            raise ValueError("StopSignals must be entered in the main thread (Python only delivers signals there)")
        for signum in self.signals:
            previous = signal.getsignal(signum)
            if previous is signal.SIG_IGN:
                continue
            self._previous[signum] = previous
            signal.signal(signum, self._handle)
        return self

    def __exit__(self, exc_type: type | None, exc: BaseException | None, traceback: TracebackType | None) -> None:
        self._restore()

    def _restore(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        del frame
        if self.received is not None:  # a second signal: stop now, the way the process did before
            self._restore()
            signal.raise_signal(signum)
            return
        self.received = signal.Signals(signum)
        for listener in list(self._listeners):
            listener()


class StopTrainingOnSignal(BaseCallback):
    """Make ``learn`` return at the next clean boundary once :class:`StopSignals` caught a signal.

    It asks the model to stop from the signal handler itself (``model.request_stop()``), so the stop
    happens at the very next collection boundary, even when the signal arrives during an update.

    :param signals: the entered :class:`StopSignals`.
    """

    def __init__(self, signals: StopSignals, verbose: int = 0):
        super().__init__(verbose)
        self.stop_signals = signals

    def _init_callback(self) -> None:
        if not hasattr(self.model, "request_stop"):
            raise ValueError(f"StopTrainingOnSignal needs an sb3_rmarl algorithm, not {type(self.model).__name__}")

    def _on_training_start(self) -> None:
        self.stop_signals.add_listener(self.model.request_stop)

    def _on_training_end(self) -> None:
        self.stop_signals.remove_listener(self.model.request_stop)

    def _on_step(self) -> bool:
        return True  # never False: SB3 would drop the current step's transition
