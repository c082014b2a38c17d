"""The timeline of one browser tab: slider, play/pause, speed, frame and event steps, readout.

The playhead is this tab's own; playback advances it by wall-clock time times
the speed, so a 1x replay keeps the recorded timing.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np
import viser
from viser._gui_api import _build_slider_marks

from guider_viz.dashboard.widgets import chosen, finite_in, on_user_update, set_value

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x", "8x")
_TICK_S = 1 / 30  # playback refresh period


class Timeline:
    """A playhead over ``[start_ns, end_ns]`` whose moves call ``on_time(t_ns)``."""

    def __init__(
        self,
        client: viser.ClientHandle,
        start_ns: int,
        end_ns: int,
        frame_times_ns: np.ndarray,
        events: Callable[[], list[tuple[int, str]]],
        on_time: Callable[[int], None],
    ) -> None:
        self.start_ns = start_ns
        self.end_ns = end_ns
        self._frames = frame_times_ns
        self._events = events
        self._on_time = on_time
        self._playing = threading.Event()
        self._closed = threading.Event()
        self._value_s = 0.0  # the playhead, seconds since the start (the slider's value once checked)
        self._duration_s = max((end_ns - start_ns) / 1e9, 0.01)
        gui = client.gui
        self.folder = gui.add_folder("Timeline")
        with self.folder:
            self.readout = gui.add_markdown("")
            self._marks = self._event_marks()
            self.slider = gui.add_slider(
                "time (s)", min=0.0, max=self._duration_s, step=0.01, initial_value=0.0, marks=self._marks or None
            )
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1x")
            self.steps = gui.add_button_group("step", ("◀ frame", "frame ▶", "◀ event", "event ▶"))
        on_user_update(self.slider, self._dragged)
        self.play.on_click(lambda _: self.toggle())
        self.steps.on_click(lambda event: self.step(event.target.value))
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _event_marks(self) -> tuple[float, ...]:
        return tuple(
            round((t - self.start_ns) / 1e9, 2) for t, _ in sorted(self._events()) if self.start_ns <= t <= self.end_ns
        )

    def refresh_marks(self) -> None:
        """Put the slider's marks on the events as they are now (after a label or a replay changed them)."""
        marks = self._event_marks()
        if marks != self._marks:
            self._marks = marks
            # viser's slider has no public setter for its marks; its props path sends this one update
            self.slider._marks = _build_slider_marks(marks or None)

    @property
    def t_ns(self) -> int:
        return self.start_ns + int(round(self._value_s * 1e9))

    def seek(self, t_ns: int) -> None:
        """Move the playhead (clamped to the recording)."""
        t_ns = min(max(int(t_ns), self.start_ns), self.end_ns)
        self._value_s = (t_ns - self.start_ns) / 1e9
        set_value(self.slider, self._value_s)  # a programmatic update: its callback does nothing
        self._moved()

    def _dragged(self) -> None:
        value = finite_in(self.slider.value, 0.0, self._duration_s)
        if value is None:  # a client can send any number: refuse it and put the slider back
            self.readout.content = (
                f"**ignored a time of {self.slider.value!r} s:** outside 0 to {self._duration_s:.2f} s"
            )
            set_value(self.slider, self._value_s)
            return
        self._value_s = value
        self._moved()

    def toggle(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            self.play.label, self.play.icon = "Play", viser.Icon.PLAYER_PLAY
        else:
            if self.t_ns >= self.end_ns:
                self.seek(self.start_ns)
            self._playing.set()
            self.play.label, self.play.icon = "Pause", viser.Icon.PLAYER_PAUSE

    def close(self) -> None:
        self._closed.set()
        self._playing.set()

    def _moved(self) -> None:
        t = self.t_ns
        frame = int(np.searchsorted(self._frames, t, side="right")) if len(self._frames) else 0
        self.readout.content = (
            f"**t = {(t - self.start_ns) / 1e9:7.2f} s** of {(self.end_ns - self.start_ns) / 1e9:.1f} s "
            f"· frame {frame}/{len(self._frames)}"
        )
        self._on_time(t)

    def step(self, which: str, count: int = 1) -> None:
        """``count`` frames or events back or forward (one seek); ``which`` is a label of the step buttons."""
        t = self.t_ns
        if which in ("◀ frame", "frame ▶"):
            times = self._frames
        else:
            times = np.array(sorted(e for e, _ in self._events()), dtype=np.int64)
        if len(times) == 0:
            return
        for _ in range(count):
            if "◀" in which:
                earlier = times[times < t - 1_000_000]
                t = int(earlier[-1]) if len(earlier) else self.start_ns
            else:
                later = times[times > t + 1_000_000]
                t = int(later[0]) if len(later) else self.end_ns
        self.seek(t)

    def _run(self) -> None:
        while not self._closed.is_set():
            self._playing.wait()
            last = time.monotonic()
            while self._playing.is_set() and not self._closed.is_set():
                time.sleep(_TICK_S)
                now = time.monotonic()
                speed = float((chosen(self.speed) or "1x").rstrip("x"))
                target = self.t_ns + int((now - last) * speed * 1e9)
                last = now
                self.seek(target)
                if target >= self.end_ns and self._playing.is_set():
                    self.toggle()
