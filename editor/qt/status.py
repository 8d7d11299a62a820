"""What the status bar and the grid's card tooltips say about the world."""

from __future__ import annotations

import html

from ..ops.world_depth import flagged
from ..world.model import World


def status_text(world: World) -> str:
    """Scenes and links: two scenes linked both ways are one link, as the grid draws them."""
    n = len(world.scenes)
    pairs = len({frozenset(key) for key in world.links})
    return f"{n} scene{'s' * (n != 1)}, {pairs} link{'s' * (pairs != 1)}"


def card_tooltip(world: World, sid: str) -> str:
    """A scene card's hover text: its title, where it stands and how it was made."""
    scene = world.scene(sid)
    where = (f"cell {scene.cell[0]}, {scene.cell[1]}" if scene.cell is not None else
             f"off-grid at ({scene.position[0]:+.2f}, {scene.position[1]:+.2f})")
    lin = scene.lineage
    parent = world.scenes.get(lin.parent or "")
    if lin.parent is None:
        made = "a root scene"
    else:
        name = f"“{parent.title}”" if parent is not None else "a deleted scene"
        made = f"spawned from {name}, yaw {lin.yaw or 0:.0f}°, step {lin.step or 0:.2f}"
    lines = [f"<b>{html.escape(scene.title)}</b>", html.escape(f"{where} · {made}")]
    if scene.depth is not None:
        lines.append(html.escape(f"depth: {scene.depth_origin or 'exact'}"))
    warning = depth_warning(world, sid)
    if warning:
        lines.append(f"<span style='color:#e0a030'>⚠ {html.escape(warning, quote=False)}</span>")
    links = len(world.neighbours(sid))
    lines.append(f"{links} link{'s' * (links != 1)}" + (" · start scene" if world.start == sid
                                                       else ""))
    return "<br>".join(lines)


def depth_warning(world: World, sid: str) -> str | None:
    """Why the card of `sid` carries a depth badge: its depth disagrees with its neighbours'
    past the limit (world_depth.flagged), in words; None when it does not."""
    scene = world.scene(sid)
    off = flagged(scene.lineage.depth_check) if scene.depth is not None else None
    if off is None:
        return None
    names = [f"“{world.scene(r).title}”" for r in scene.lineage.depth_check.get(
        "references", []) if r in world.scenes]
    against = f" ({', '.join(names)})" if names else ""
    return (f"Its depth disagrees with its neighbours'{against} by {100 * off:.0f} % "
            "(median): in 3-D its surfaces will not meet theirs")
