"""One lock per Memory, so that threads sharing a memory never meet inside it.

The rule (docs/robustness.md "Threads"): `observe`, `localize`, `blocked_ahead`, `relocalize`,
`reset_context` and `save` of one Memory run one at a time (a re-entrant lock held for the call);
anything else that reads a memory another thread is changing (its attributes, `to_networkx`,
`place_positions`, ...) belongs inside `with memory.locked():`. The locks live here, keyed weakly by
the memory, so that a Memory still copies and pickles as plain data.
"""

from __future__ import annotations

import functools
import threading
import weakref

_locks: "weakref.WeakKeyDictionary[object, threading.RLock]" = weakref.WeakKeyDictionary()
_guard = threading.Lock()


def lock_of(obj) -> threading.RLock:
    """The re-entrant lock of `obj`, made on first use."""
    lock = _locks.get(obj)
    if lock is None:
        with _guard:
            lock = _locks.get(obj)
            if lock is None:
                lock = _locks[obj] = threading.RLock()
    return lock


def serialized(method):
    """Run `method` holding its object's lock."""
    @functools.wraps(method)
    def call(self, *args, **kwargs):
        with lock_of(self):
            return method(self, *args, **kwargs)
    return call
