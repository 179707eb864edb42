"""The replay schedule's arithmetic, shared by `Memory` and the compiled frame
(`_kernels.frame_replay`): plain Python, compiled inline where a kernel calls it."""

from __future__ import annotations

try:
    from numba.extending import register_jitable as _jitable
except ImportError:  # the NumPy engine works without numba
    def _jitable(f):
        return f


@_jitable
def replay_quota(frames, batch_size, owed, budget):
    """Replay inputs for a frame (`MemoryParams.replay_budget`): the `owed` inputs spread over the
    frames left in this mini-batch, all of them (-1) on its last frame, capped at `budget` where
    it is > 0. `frames`: the frames learned once this one is counted."""
    done = frames % batch_size  # (this frame included)
    if done == 0:  # the mini-batch ends on this frame
        return -1
    left = batch_size - done + 1
    quota = -(-owed // left)
    return min(quota, budget) if budget > 0 else quota
