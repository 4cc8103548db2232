"""The one stamp joiner of the pipeline: the parts of one keyframe, joined by their header stamp.

Every message of one keyframe carries the keyframe's original image stamp (message_filters is not
in our stack, and the contract is simpler): a keyframe is complete when one item of each part has
arrived with that stamp (within ``tolerance_ns`` of the first part's stamp, for two cameras whose
stamps differ slightly). Used for the streams a keyframe consumer needs (images, pose, depth,
semantics), the left/right images of keyframe_node and the places/objects of the scene graph.

Rules:

- Joins are released in stamp order (an update never overtakes an earlier one), so a complete
  stamp waits behind an incomplete earlier one.
- ``hold``: the caller holds complete stamps back while something they need is missing (e.g. no
  CameraInfo yet); they are kept, not dropped, and released once the caller stops holding.
- Bounded wait: an incomplete stamp expires when every part it lacks has already delivered a
  later stamp (streams are reliable and ordered, so that part will never come), or ``timeout_ns``
  after its first part arrived, or when more than ``max_pending`` stamps wait. An expired stamp is
  released with its ``missing`` parts named when ``partial`` (the scene graph takes places without
  objects), else dropped and reported with them (:attr:`JoinResult.expired`).
- A part delivered again for a stamp it already gave, or for a stamp already released, is refused
  (:meth:`StampJoiner.add` returns why): stamps never go backwards.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class Joined:
    """One keyframe's parts (``items`` by part name) and the parts that never came (``missing``)."""

    stamp_ns: int
    items: dict[str, Any]
    missing: tuple[str, ...] = ()


@dataclass
class JoinResult:
    released: list[Joined] = field(default_factory=list)
    expired: list[Joined] = field(default_factory=list)  # dropped incomplete stamps (not ``partial``)


@dataclass
class _Slot:
    first_ns: int  # arrival time of its first part (now_ns clock)
    items: dict[str, Any] = field(default_factory=dict)
    stamps: dict[str, int] = field(default_factory=dict)


class StampJoiner:
    """Joins items of the named ``parts`` by stamp; see the module docstring for the rules."""

    def __init__(
        self,
        parts: Iterable[str],
        *,
        timeout_ns: int = 10 * NS_PER_S,
        tolerance_ns: int = 0,
        max_pending: int = 50,
        partial: bool = False,
    ) -> None:
        self.parts = tuple(parts)
        if not self.parts or len(set(self.parts)) != len(self.parts):
            raise ValueError(f"StampJoiner: part names must be unique and non-empty, got {self.parts}")
        if timeout_ns < 0 or tolerance_ns < 0 or max_pending < 1:
            raise ValueError("StampJoiner: timeout and tolerance must be >= 0 and max_pending >= 1")
        self.timeout_ns, self.tolerance_ns = int(timeout_ns), int(tolerance_ns)
        self.max_pending, self.partial = int(max_pending), partial
        self._pending: dict[int, _Slot] = {}
        self._latest: dict[str, int] = {}  # newest stamp delivered per part
        self.released_ns: int | None = None  # newest stamp released (joins never go behind it)
        self.refused = 0

    # ---------------------------------------------------------------- input
    def add(self, part: str, stamp_ns: int, item: Any, now_ns: int) -> str | None:
        """Add ``item`` of ``part`` at ``stamp_ns``; ``None`` if taken, else why it was refused."""
        if part not in self.parts:
            raise KeyError(f"StampJoiner: unknown part {part!r}, expected one of {self.parts}")
        stamp_ns = int(stamp_ns)
        if self.released_ns is not None and stamp_ns <= self.released_ns:
            if self._match(stamp_ns, part) is None:
                self.refused += 1
                return (f"stamp {stamp_ns} is not after the last released keyframe {self.released_ns} "
                        "(stamp repeated or going backwards)")
        key = self._match(stamp_ns, part)
        if key is None:
            key = stamp_ns
            if key in self._pending and part in self._pending[key].items:
                self.refused += 1
                return f"part {part!r} repeated for stamp {stamp_ns}"
        slot = self._pending.setdefault(key, _Slot(now_ns))
        slot.items[part], slot.stamps[part] = item, stamp_ns
        self._latest[part] = max(stamp_ns, self._latest.get(part, stamp_ns))
        if part == self.parts[0] and key != stamp_ns:  # the first part's stamp is the keyframe's
            self._pending[stamp_ns] = self._pending.pop(key)
        return None

    def _match(self, stamp_ns: int, part: str) -> int | None:
        """The pending stamp within tolerance that lacks ``part`` (nearest), if any."""
        best = None
        for key, slot in self._pending.items():
            if part in slot.items:
                continue
            d = abs(key - stamp_ns)
            if d <= self.tolerance_ns and (best is None or d < abs(best - stamp_ns)):
                best = key
        return best

    # ---------------------------------------------------------------- output
    def pop(self, now_ns: int, hold: bool = False) -> JoinResult:
        """Release what is complete (unless ``hold``) or expired, in stamp order."""
        out = JoinResult()
        while self._pending:
            stamp = min(self._pending)
            slot = self._pending[stamp]
            missing = tuple(p for p in self.parts if p not in slot.items)
            expired = self._expired(stamp, slot, missing, now_ns)
            if (missing or hold) and not expired:
                break
            del self._pending[stamp]
            if missing and not self.partial or (hold and not missing):
                out.expired.append(Joined(stamp, slot.items, missing))
                continue
            self.released_ns = stamp
            out.released.append(Joined(stamp, slot.items, missing))
        return out

    def _expired(self, stamp: int, slot: _Slot, missing: tuple[str, ...], now_ns: int) -> bool:
        if now_ns - slot.first_ns >= self.timeout_ns or len(self._pending) > self.max_pending:
            return True
        return bool(missing) and all(self._latest.get(p, -1) > stamp + self.tolerance_ns for p in missing)

    def __len__(self) -> int:
        return len(self._pending)

    @property
    def pending_stamps(self) -> list[int]:
        return sorted(self._pending)
