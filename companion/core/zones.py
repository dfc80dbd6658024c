"""Zone selection: which anchor owns the robot's position (paper §III-D), corridor or open site.

The corridor is cut into contiguous zones along one map axis (``CorridorConfig.axis``),
each owned by one anchor (``SiteConfig.zones``). The tracker turns the along-corridor
coordinate of every pose into the *active* zone with four rules:

* **adjacent only**: a change to a neighbouring zone is a normal transition; a change to
  a zone further away (B→C) cannot happen by driving at 20 Hz and is treated as a pose
  glitch (a Cartographer jump, a bad transform): it is logged, counted, and the zone
  stays. If the far zone persists for ``fusion.zone.jump_accept_cycles`` consecutive
  cycles it is accepted as a re-localisation, so a real jump cannot lock the tracker
  into the wrong zone forever;
* **cooldown**: at least ``fusion.zone.cooldown_cycles`` cycles between two anchor switches,
  halved (integer division) while the pose is inside a turnaround area;
* **spatial hysteresis**: to leave the current zone the pose must be
  ``fusion.zone.hysteresis_m`` past the shared boundary. The paper relies on the cooldown
  alone; with it alone, jitter of a few centimetres around a boundary still switches
  every ``cooldown`` cycles (each switch restarts the landmark ramp and creates a new
  first sighting). The margin removes those switches; set it to 0 for the paper's rule;
* **turnaround areas**: the first and last ``corridor.turnaround_m`` of the corridor
  (and anything beyond its ends).

On an open site (``SiteConfig.layout = "open"``, e.g. a plaza) there is no corridor axis:
``NearestAnchorSelector`` gives the zone to the anchor nearest the pose in 2D, with the same
cooldown and a hysteresis in distance (another anchor must be ``zone.hysteresis_m`` nearer),
and no turnaround areas. ``make_zone_selector`` picks the one the site asks for.

Everything is driven by calls to ``update``/``update_xy`` (one per fusion cycle); no clocks.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

from shared.config import SiteConfig
from shared.records import ZoneResume

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Zone:
    """One zone of the corridor.

    Attributes:
        index: Position in the zone order along the axis (0 = first).
        name: Zone name (by convention its anchor's id).
        anchor: Site id of the owning anchor.
        start: Start along the axis (inclusive), ``-inf`` for an open first zone.
        end: End along the axis (exclusive), ``+inf`` for an open last zone.
    """

    index: int
    name: str
    anchor: str
    start: float
    end: float


@dataclass(frozen=True)
class ZoneState:
    """The tracker's outcome for one cycle.

    Attributes:
        zone: The active zone.
        located: The zone the coordinate falls in (may differ while held or rejected).
        turnaround: Whether the coordinate is inside a turnaround area.
        switched: True on the cycle the active zone changed (including the first cycle).
        cycles_since_switch: Cycles since the last switch (0 on the switch cycle).
        glitch: True while a non-adjacent zone is being rejected.
        glitches: Glitch episodes since start.
        switches: Zone switches since start (the initial zone is not a switch).
        cooldown: The cooldown (cycles) that applied this cycle.
    """

    zone: Zone
    located: Zone
    turnaround: bool
    switched: bool
    cycles_since_switch: int
    glitch: bool
    glitches: int
    switches: int
    cooldown: int


class ZoneMap:
    """The static zone geometry of a site."""

    def __init__(self, site: SiteConfig) -> None:
        """Build the zone list from ``site.zones`` (validated contiguous and ordered).

        Args:
            site: The site configuration.
        """
        anchors = {a.id: a for a in site.anchors}
        zones: list[Zone] = []
        for i, z in enumerate(site.zones):
            zones.append(
                Zone(
                    index=i,
                    name=z.name,
                    anchor=anchors[z.anchor].id,
                    start=-math.inf if z.start_m is None else z.start_m,
                    end=math.inf if z.end_m is None else z.end_m,
                )
            )
        self.zones: tuple[Zone, ...] = tuple(zones)
        c = site.corridor
        self.axis = c.axis
        self._ta_low = c.origin_m + c.turnaround_m
        self._ta_high = c.origin_m + c.length_m - c.turnaround_m

    def along(self, x: float, y: float) -> float:
        """The along-corridor coordinate of a map-frame position."""
        return x if self.axis == "x" else y

    def locate(self, along: float) -> Zone:
        """The zone containing ``along``; outside all zones, the nearer end zone."""
        for z in self.zones:
            if z.start <= along < z.end:
                return z
        return self.zones[0] if along < self.zones[0].start else self.zones[-1]

    def in_turnaround(self, along: float) -> bool:
        """Whether ``along`` lies within ``turnaround_m`` of either corridor end (or beyond)."""
        return along < self._ta_low or along >= self._ta_high


class ZoneTracker:
    """Turns successive along-corridor coordinates into the active zone (see module doc)."""

    def __init__(self, site: SiteConfig) -> None:
        """Create a tracker with no zone yet; the first ``update`` sets it.

        Args:
            site: The site configuration (zones, corridor, ``fusion`` tuning).
        """
        self.map = ZoneMap(site)
        f = site.fusion
        self._cooldown = f.zone.cooldown_cycles
        self._hysteresis = f.zone.hysteresis_m
        self._jump_accept = f.zone.jump_accept_cycles
        self._current: Zone | None = None
        self._since = 0
        self._switches = 0
        self._glitches = 0
        self._jump_zone: Zone | None = None
        self._jump_cycles = 0

    @property
    def current(self) -> Zone | None:
        """The active zone, None before the first update."""
        return self._current

    def state(self) -> ZoneResume | None:
        """The tracker's state to resume from (``restore``); None before the first update."""
        cur = self._current
        if cur is None:
            return None
        return ZoneResume(cur.name, self._since, self._switches, self._glitches)

    def restore(self, state: ZoneResume) -> bool:
        """Take the active zone and counts of ``state``; False (unchanged) for an unknown zone."""
        zone = next((z for z in self.map.zones if z.name == state.zone), None)
        if zone is None:
            return False
        self._current, self._since = zone, state.since
        self._switches, self._glitches = state.switches, state.glitches
        self._jump_zone, self._jump_cycles = None, 0
        return True

    def _past_boundary(self, cur: Zone, target: Zone, along: float) -> bool:
        if target.index > cur.index:
            return along >= cur.end + self._hysteresis
        return along < cur.start - self._hysteresis

    def update_xy(self, x: float, y: float) -> ZoneState:
        """Advance one cycle at this site-frame position (its along-corridor coordinate)."""
        return self.update(self.map.along(x, y))

    def update(self, along: float) -> ZoneState:
        """Advance one cycle with the pose's along-corridor coordinate.

        Args:
            along: Along-corridor coordinate of the pose (m, map frame); must be finite.

        Returns:
            The zone state of this cycle.
        """
        located = self.map.locate(along)
        turnaround = self.map.in_turnaround(along)
        cooldown = self._cooldown // 2 if turnaround else self._cooldown
        cur = self._current
        if cur is None:
            self._current = located
            self._since = 0
            return self._state(located, turnaround, True, False, cooldown)

        self._since += 1
        switched = False
        glitch = False
        step = located.index - cur.index
        if step == 0:
            self._jump_zone = None
        elif abs(step) == 1:
            self._jump_zone = None
            if self._since >= cooldown and self._past_boundary(cur, located, along):
                switched = True
        else:
            if self._jump_zone != located:
                self._jump_zone = located
                self._jump_cycles = 0
                self._glitches += 1
                _log.warning(
                    "pose glitch: zone jump %s -> %s at %.2f m rejected (only adjacent "
                    "transitions are accepted)",
                    cur.name,
                    located.name,
                    along,
                )
            self._jump_cycles += 1
            if self._jump_cycles >= self._jump_accept:
                _log.warning(
                    "zone %s persisted %d cycles: accepted as a re-localisation from %s",
                    located.name,
                    self._jump_cycles,
                    cur.name,
                )
                self._jump_zone = None
                switched = True
            else:
                glitch = True
        if switched:
            self._current = located
            self._since = 0
            self._switches += 1
        assert self._current is not None
        return self._state(located, turnaround, switched, glitch, cooldown)

    def _state(
        self, located: Zone, turnaround: bool, switched: bool, glitch: bool, cooldown: int
    ) -> ZoneState:
        assert self._current is not None
        return ZoneState(
            zone=self._current,
            located=located,
            turnaround=turnaround,
            switched=switched,
            cycles_since_switch=self._since,
            glitch=glitch,
            glitches=self._glitches,
            switches=self._switches,
            cooldown=cooldown,
        )


class NearestAnchorSelector:
    """Zones on an open site (``layout = "open"``): the anchor nearest to the pose owns it.

    Each zone of ``site.zones`` names an anchor (no bounds). Every cycle the zone whose
    anchor is nearest (2D, site frame) to the pose is *located*; the active zone moves to
    it only when it is ``fusion.zone.hysteresis_m`` nearer than the active zone's anchor
    (so a pose half-way between two anchors does not flip every cooldown) and at least
    ``fusion.zone.cooldown_cycles`` cycles have passed since the last switch. There are no
    turnaround areas and no adjacency (any anchor can be the next), so no pose glitches:
    a Cartographer jump that makes another anchor nearer is a real move of the estimate.
    On a tie the zone listed first wins the first cycle, and a tie never switches.
    """

    def __init__(self, site: SiteConfig) -> None:
        """Create the selector with no zone yet; the first ``update_xy`` sets it.

        Args:
            site: The site configuration (anchors, zones, ``fusion`` tuning).
        """
        anchors = {a.id: a for a in site.anchors}
        self.zones: tuple[Zone, ...] = tuple(
            Zone(index=i, name=z.name, anchor=z.anchor, start=-math.inf, end=math.inf)
            for i, z in enumerate(site.zones)
        )
        self._xy = tuple((anchors[z.anchor].x, anchors[z.anchor].y) for z in self.zones)
        f = site.fusion
        self._cooldown = f.zone.cooldown_cycles
        self._hysteresis = f.zone.hysteresis_m
        self._current: Zone | None = None
        self._since = 0
        self._switches = 0

    @property
    def current(self) -> Zone | None:
        """The active zone, None before the first update."""
        return self._current

    def state(self) -> ZoneResume | None:
        """The selector's state to resume from (``restore``); None before the first update."""
        cur = self._current
        return None if cur is None else ZoneResume(cur.name, self._since, self._switches, 0)

    def restore(self, state: ZoneResume) -> bool:
        """Take the active zone and counts of ``state``; False (unchanged) for an unknown zone."""
        zone = next((z for z in self.zones if z.name == state.zone), None)
        if zone is None:
            return False
        self._current, self._since, self._switches = zone, state.since, state.switches
        return True

    def distances(self, x: float, y: float) -> tuple[float, ...]:
        """Horizontal distance from ``(x, y)`` to each zone's anchor, in zone order."""
        return tuple(math.hypot(ax - x, ay - y) for ax, ay in self._xy)

    def update_xy(self, x: float, y: float) -> ZoneState:
        """Advance one cycle with the pose's site-frame position (finite)."""
        d = self.distances(x, y)
        near = min(range(len(d)), key=d.__getitem__)  # the first listed wins a tie
        located = self.zones[near]
        cur = self._current
        switched = False
        if cur is None:
            self._current = located
            self._since = 0
            switched = True
        else:
            self._since += 1
            if (
                near != cur.index
                and d[near] + self._hysteresis < d[cur.index]
                and self._since >= self._cooldown
            ):
                self._current = located
                self._since = 0
                self._switches += 1
                switched = True
        assert self._current is not None
        return ZoneState(
            zone=self._current, located=located, turnaround=False, switched=switched,
            cycles_since_switch=self._since, glitch=False, glitches=0,
            switches=self._switches, cooldown=self._cooldown,
        )


class ZoneSelector(Protocol):
    """What ``FusionCycle`` needs from a zone selector.

    ``ZoneTracker`` (``layout = "corridor"``) and ``NearestAnchorSelector`` (``"open"``)
    are the two the product ships (``make_zone_selector``); a test may pass its own to
    ``FusionCycle(..., zones=...)``.
    """

    @property
    def current(self) -> Zone | None:
        """The active zone, or None before the first update."""
        ...

    def update_xy(self, x: float, y: float) -> ZoneState:
        """Advance one cycle at this site-frame position."""
        ...


def make_zone_selector(site: SiteConfig) -> ZoneSelector:
    """The site's zone selector: ``ZoneTracker`` on a corridor, nearest anchor on an open site."""
    if site.layout == "open":
        return NearestAnchorSelector(site)
    return ZoneTracker(site)
