"""Playback clock of the viewer: frame index, play/pause, speed, loop; independent of viser.

A background thread advances the frame every ``dt / speed`` seconds while playing and calls
``on_frame(i)``; :meth:`Playback.seek` jumps (and also calls ``on_frame``).
"""

from __future__ import annotations

import threading
import time
from typing import Callable

SPEEDS = ("0.1x", "0.25x", "0.5x", "1x", "2x", "4x", "8x")


def parse_speed(label: str) -> float:
    """``"0.5x"`` -> 0.5."""
    s = str(label).strip().rstrip("x")
    v = float(s)
    if not v > 0:
        raise ValueError(f"playback speed must be positive, got {label!r}")
    return v


class Playback:
    """Frame clock over ``num_frames`` frames of ``dt`` seconds."""

    def __init__(self, num_frames: int, dt: float, on_frame: Callable[[int], None], speed: float = 1.0, loop: bool = True):
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.num_frames = max(1, int(num_frames))
        self.dt = float(dt)
        self.speed = float(speed)
        self.loop = bool(loop)
        self.frame = 0
        self.playing = False
        self._on_frame = on_frame
        self._thread = threading.Thread(target=self._run, name="vwarp-playback", daemon=True)
        self._thread.start()

    def reset(self, num_frames: int, dt: float) -> None:
        """A new clip: pause at frame 0."""
        with self._lock:
            self.num_frames = max(1, int(num_frames))
            self.dt = float(dt)
            self.frame = 0
            self.playing = False

    def seek(self, frame: int, notify: bool = True) -> int:
        f = min(max(int(frame), 0), self.num_frames - 1)
        with self._lock:
            self.frame = f
        if notify:
            self._on_frame(f)
        return f

    def play(self) -> None:
        with self._lock:
            if self.frame >= self.num_frames - 1:
                self.frame = 0
            self.playing = True
        self._wake.set()

    def pause(self) -> None:
        with self._lock:
            self.playing = False

    def toggle(self) -> bool:
        if self.playing:
            self.pause()
        else:
            self.play()
        return self.playing

    def stop(self) -> None:
        """End the thread."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self.playing:
                self._wake.wait(0.2)
                self._wake.clear()
                next_t = time.monotonic()
                continue
            period = self.dt / max(self.speed, 1e-6)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()  # fell behind: do not try to catch up
            if self._stop.is_set() or not self.playing:
                continue
            with self._lock:
                f = self.frame + 1
                if f >= self.num_frames:
                    if self.loop:
                        f = 0
                    else:
                        f = self.num_frames - 1
                        self.playing = False
                self.frame = f
            try:
                self._on_frame(f)
            except Exception as e:  # never kill the clock on a display error
                print(f"(vwarp.viewer) playback: {type(e).__name__}: {e}")
