"""The grid's helpers that need no view of their own: cards cached as thumbnails when
zoomed out, the rectangle the cards cover without asking every item, the card an arrow key
leads to, and the placeholders of the jobs that make scenes."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QRectF
from PySide6.QtWidgets import QGraphicsItem


# A zoomed-out card's picture of itself, at this fraction of its size.
CACHED_SIZE = 0.4


def cache_as_thumbnail(node, low_detail: bool) -> None:
    """Zoomed out, a card shows its thumbnail only and keeps a small picture of itself that
    Qt scales without calling Python: the card draws itself at CACHED_SIZE (`unit`) and
    the item is scaled back up, so the cache, made at the item's own size, is small.
    Zoomed in, it paints itself at full size (titles sharp)."""
    unit = CACHED_SIZE if low_detail else 1.0
    if node.unit != unit:
        node.prepareGeometryChange()
        node.unit, node.thumbnail_only = unit, low_detail
        node.setScale(1.0 / unit)
    node.setCacheMode(QGraphicsItem.ItemCoordinateCache if low_detail
                      else QGraphicsItem.NoCache)


def covering_rect(items, width: float, height: float) -> QRectF:
    """The rectangle that items of `width` × `height` centred at their positions cover."""
    if not items:
        return QRectF()
    at = np.array([(i.pos().x(), i.pos().y()) for i in items])
    (x0, y0), (x1, y1) = at.min(axis=0), at.max(axis=0)
    return QRectF(x0 - width / 2, y0 - height / 2, x1 - x0 + width, y1 - y0 + height)


def card_towards(cards: dict, sid: str, delta: tuple[int, int]) -> str | None:
    """The card nearest `sid`'s in the direction `delta` (arrow keys), across the
    direction counting double; None if there is none that way."""
    here = cards[sid].pos()
    best, best_score = None, None
    for other, card in cards.items():
        d = card.pos() - here
        along = d.x() * delta[0] + d.y() * delta[1]
        if other == sid or along <= 1:
            continue
        score = along + 2 * (abs(d.x() * delta[1]) + abs(d.y() * delta[0]))
        if best_score is None or score < best_score:
            best, best_score = other, score
    return best


def watch_jobs(grid, jobs) -> None:
    """A placeholder on `grid` for every job of `jobs` that carries a `pending`, and for
    every cell in flight of a job making several at once (`in_flight`: a grow's)."""
    def added(job_id):
        pending = jobs.jobs[job_id].meta.get("pending")
        if pending is not None:
            grid.add_placeholder(job_id, pending)

    def changed(job_id):
        job = jobs.jobs.get(job_id)
        if job is None:
            return
        if "in_flight" in job.meta:
            show_in_flight(grid, job_id, job.meta["in_flight"])
        if job_id in grid.placeholders and job.total:
            grid.set_placeholder_progress(job_id, job.done / job.total)

    def ended(job_id):
        show_in_flight(grid, job_id, ())
        grid.remove_placeholder(job_id)

    jobs.jobAdded.connect(added)
    jobs.jobChanged.connect(changed)
    jobs.jobEnded.connect(ended)


def show_in_flight(grid, job_id: int, pending) -> None:
    """The placeholders of a job's cells in flight, by (job id, cell): one per `Pending`."""
    wanted = {(job_id, p.cell): p for p in pending}
    for key in [k for k in grid.placeholders if isinstance(k, tuple) and k[0] == job_id]:
        if key not in wanted:
            grid.remove_placeholder(key)
    for key, p in wanted.items():
        if key not in grid.placeholders:
            grid.add_placeholder(key, p)


def placeholder_order(item) -> tuple:
    """Placeholders in job order (a grow's cells within their job's place)."""
    key = item[0]
    return (key, ()) if isinstance(key, int) else key
