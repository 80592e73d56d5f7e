"""Lower envelope of lines ``a·y + b`` at a fixed sorted set of query points (a Li Chao tree), O(1) reset.

Shared by the solvers that price far predecessors at once (``dag-dp``, ``ssp``): the line of predecessor ``j``
is ``-2·y_j·y + (c_j + y_j²)``, so the cheapest far predecessor of a weed at ``y`` is the envelope's minimum
there. Exact with Python integers (``ssp``'s grid costs) and with floats (``dag-dp``).
"""

from __future__ import annotations


class LowerEnvelope:
    """Minimum of lines ``a·y + b`` at ``points`` (sorted, distinct); insert O(log n), query O(log n)."""

    def __init__(self, points: list[float] | list[int]) -> None:
        self.pts: list[float] = list(points)
        size = 4 * max(1, len(points))
        self.a: list[float] = [0] * size
        self.b: list[float] = [0] * size
        self.id = [-1] * size
        self.stamp = [0] * size
        self.version = 1

    def reset(self) -> None:
        """Forget every line (stale tree nodes are told apart by their stamp)."""
        self.version += 1

    def insert(self, a: float, b: float, ident: int) -> None:
        pts, version = self.pts, self.version
        la, lb, lid, stamp = self.a, self.b, self.id, self.stamp
        node, lo, hi = 1, 0, len(pts) - 1
        while True:
            if stamp[node] != version:
                la[node], lb[node], lid[node], stamp[node] = a, b, ident, version
                return
            mid = (lo + hi) >> 1
            xm = pts[mid]
            if a * xm + b < la[node] * xm + lb[node]:
                la[node], a = a, la[node]
                lb[node], b = b, lb[node]
                lid[node], ident = ident, lid[node]
            if lo == hi:
                return
            xl, xh = pts[lo], pts[hi]
            if a * xl + b < la[node] * xl + lb[node]:
                node, hi = 2 * node, mid
            elif a * xh + b < la[node] * xh + lb[node]:
                node, lo = 2 * node + 1, mid + 1
            else:
                return

    def query(self, pos: int) -> tuple[float, int]:
        """``(value, id)`` of the line lowest at ``pts[pos]``; ``id = -1`` when empty."""
        pts, version = self.pts, self.version
        la, lb, lid, stamp = self.a, self.b, self.id, self.stamp
        x = pts[pos]
        node, lo, hi = 1, 0, len(pts) - 1
        best: float = 0
        best_id = -1
        while stamp[node] == version:
            v = la[node] * x + lb[node]
            if best_id < 0 or v < best:
                best, best_id = v, lid[node]
            if lo == hi:
                break
            mid = (lo + hi) >> 1
            if pos <= mid:
                node, hi = 2 * node, mid
            else:
                node, lo = 2 * node + 1, mid + 1
        return best, best_id
