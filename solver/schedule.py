"""Which frames an optimisation step uses: progressive sampling and frame pairs.

numpy only. Progressive sampling (Bednarik et al.): the window starts as the
`initial` middle frames; from `start` to `end` (fractions of the iterations) it
widens one frame at a time, alternating sides, until it covers the sequence.
Frames drawn less often so far are drawn more.
"""

from __future__ import annotations

import numpy as np


def window_at(
    progress: float, n_frames: int, initial: int = 5, start: float = 0.15, end: float = 0.75
) -> tuple[int, int]:
    """The window [lo, hi) of frames in use at `progress` (0..1 of the iterations)."""
    initial = min(initial, n_frames)
    lo = (n_frames - initial) // 2
    hi = lo + initial
    missing = n_frames - initial
    if missing == 0:
        return 0, n_frames
    if progress <= start:
        added = 0
    elif progress >= end or end <= start:
        added = missing
    else:
        added = int(np.floor((progress - start) / (end - start) * missing))
    # Alternate sides, first towards the end; a side that is full gives its turn.
    left_room, right_room = lo, n_frames - hi
    for step in range(added):
        if (step % 2 == 0 and right_room > 0) or left_room == 0:
            hi += 1
            right_room -= 1
        else:
            lo -= 1
            left_room -= 1
    return lo, hi


class FrameSampler:
    """Draws the frame pairs of each step.

    Args:
        n_frames: T.
        delta: largest |i - j| of a pair (adjacent sampling).
        mode: "adjacent" (within delta) or "random" (any two frames).
        progressive: use the widening window; else the whole sequence always.
    """

    def __init__(
        self,
        n_frames: int,
        delta: int = 1,
        mode: str = "adjacent",
        progressive: bool = True,
        initial: int = 5,
        start: float = 0.15,
        end: float = 0.75,
    ) -> None:
        if n_frames < 2:
            raise ValueError("need at least 2 frames")
        if mode not in ("adjacent", "random"):
            raise ValueError(f"unknown pair sampling {mode!r}")
        self.n_frames = n_frames
        self.delta = delta
        self.mode = mode
        self.progressive = progressive
        self.initial, self.start, self.end = initial, start, end
        self.counts = np.zeros(n_frames, dtype=np.int64)

    def window(self, progress: float) -> tuple[int, int]:
        if not self.progressive:
            return 0, self.n_frames
        return window_at(progress, self.n_frames, self.initial, self.start, self.end)

    def pairs(self, progress: float, n_pairs: int, rng: np.random.Generator) -> np.ndarray:
        """(n_pairs, 2) int frame indices (i, j), i != j, inside the window."""
        lo, hi = self.window(progress)
        frames = np.arange(lo, hi)
        out = np.empty((n_pairs, 2), dtype=np.int64)
        for k in range(n_pairs):
            weight = 1.0 / (1.0 + self.counts[lo:hi])
            i = int(rng.choice(frames, p=weight / weight.sum()))
            if self.mode == "random":
                others = frames[frames != i]
            else:
                others = frames[(np.abs(frames - i) <= self.delta) & (frames != i)]
            w_other = 1.0 / (1.0 + self.counts[others])
            j = int(rng.choice(others, p=w_other / w_other.sum()))
            out[k] = (i, j)
            self.counts[[i, j]] += 1
        return out

    def state_dict(self) -> dict:
        return {"counts": self.counts.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.counts = np.asarray(state["counts"], dtype=np.int64).copy()
