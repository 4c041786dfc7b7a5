"""Lockstep pairing: the messages of a block's input topics that belong to one sample, paired
by the sample's stamp (integer ns), the step completing when all have come. Plain Python: the
blocks' nodes feed it from their subscriptions.
"""
from __future__ import annotations

from typing import Any, Callable, Iterable


class Pairing:
    """Pairs the messages of several topics that belong to the same sample, by the sample's stamp.

    A step completes when every topic has delivered its message for that stamp, and steps
    complete in stamp order. Nothing can shift the pairing: a message for a stamp at or before the
    last completed step (a duplicate, a stranger), a second message for a pending stamp, and
    messages whose partner never came when a later step completes, are reported to
    ``on_mismatch`` and dropped. With ``newest`` (wall-clock inputs that keep only the newest
    sample) a partner that never came belongs to a sample the block skipped: dropped silently
    (the block counts its skipped samples from the stamps).
    """

    def __init__(self, names: Iterable[str], on_complete: Callable[..., None],
                 on_mismatch: Callable[[str], None], newest: bool = False):
        self._names = tuple(names)
        self._pending: dict[int, dict[str, Any]] = {}
        self._last: int | None = None
        self._on_complete = on_complete
        self._on_mismatch = on_mismatch
        self._newest = newest
        self.mismatches = 0

    def _drop(self, text: str) -> None:
        self.mismatches += 1
        self._on_mismatch(text)

    def put(self, name: str, stamp: int, value: Any) -> None:
        """``value`` of topic ``name`` for the sample stamped ``stamp`` (ns)."""
        if self._last is not None and stamp <= self._last:
            self._drop(f'{name} for the sample at {stamp * 1e-9:.9f} s came after that step '
                       'was done: dropped')
            return
        slot = self._pending.setdefault(stamp, {})
        if name in slot:
            self._drop(f'a second {name} for the sample at {stamp * 1e-9:.9f} s: dropped '
                       '(the first is used)')
            return
        slot[name] = value
        if len(slot) < len(self._names):
            return
        del self._pending[stamp]
        for old in sorted(k for k in self._pending if k < stamp):
            left = self._pending.pop(old)
            if self._newest:
                continue
            self._drop(f'{", ".join(left)} for the sample at {old * 1e-9:.9f} s never got '
                       f'{", ".join(n for n in self._names if n not in left)}: dropped')
        self._last = stamp
        self._on_complete(stamp, **slot)

    def pending(self) -> dict[str, int]:
        """Messages waiting for their partners, per topic."""
        return {n: sum(n in slot for slot in self._pending.values()) for n in self._names}
