"""The autorotation landing: engine cut at height, steady autorotative descent, flare, touchdown.

The reference hovers `hold` s at the start point, `height` m above the ground (fly it with the
env's `origin_agl` equal to `height`), then the engine is cut: `events()` asks the env to switch
rc-heli's governor off and its throttle to 0 at that time (`engine=on` leaves the engine
running: a powered descent and flare on the same path). The vertical speed then blends to
-`descent` m/s over `entry` s (min-jerk), stays there, and the flare blends it back to 0 from
`flare` m above the ground, reaching rest with the centre of gravity `contact` m above the
ground (rc-heli's crash height: its skids are 0.2 m below the CG). The horizontal speed follows
the same blends to `speed` m/s (east) and back. Attitude from differential flatness, heading 0.
The touchdown itself is the env's ground contact shortly after.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from flightrl.manoeuvres.base import RefSample, wrap_angle
from flightrl.manoeuvres.flatness import G, flat_attitude
from flightrl.manoeuvres.params import Manoeuvre, param
from flightrl.manoeuvres.profiles import blend_move

# rc-heli's engine cut: governor off, manual throttle 0 (aircraft/rc-heli/README.md).
ENGINE_OFF = (("fcs/governor-active-norm", 0.0), ("fcs/throttle-cmd-norm", 0.0))


def _ramp(t: np.ndarray, start: float, duration: float) -> tuple[np.ndarray, ...]:
    """A min-jerk blend 0 -> 1 over [start, start + duration] s: its time integral (s), the blend
    and its first three time derivatives."""
    s, s1, s2, s3 = blend_move(t, start, duration)
    u = np.clip((t - start) / duration, 0.0, 1.0)
    integral = duration * u**4 * (2.5 - 3.0 * u + u**2) + np.maximum(t - start - duration, 0.0)
    return integral, s, s1, s2, s3


@dataclass
class Autorotation(Manoeuvre):
    """Autorotation: engine cut at `height`, steady descent, flare and touchdown."""

    name: ClassVar[str] = "autorotation"
    height: float = param(25.0, "m", "height of the start point (and the cut) above the ground",
                          low=0.0, strict=True)
    descent: float = param(7.0, "m/s", "steady autorotative descent rate", low=0.0, strict=True)
    speed: float = param(0.0, "m/s", "forward (east) speed in the glide", low=0.0)
    entry: float = param(2.0, "s", "time from the cut to the steady descent", low=0.0,
                         strict=True)
    flare: float = param(5.0, "m", "height above the ground where the flare starts", low=0.0,
                         strict=True)
    contact: float = param(0.25, "m", "CG height above the ground at rest after the flare",
                           low=0.0)
    settle: float = param(1.0, "s", "time the reference rests at the ground point", low=0.0)
    engine: str = param("off", "", "engine after the cut", choices=("off", "on"))
    hold: float = param(1.0, "s", "hover before the cut", low=0.0)

    def _setup(self) -> None:
        if not self.contact < self.flare < self.height:
            raise ValueError(f"autorotation: needs contact < flare < height, got contact="
                             f"{self.contact:g}, flare={self.flare:g}, height={self.height:g} m")
        d = self.descent
        if 1.875 * d / self.entry >= 0.9 * G:  # min-jerk peak acceleration: 1.875 v / T
            raise ValueError(f"autorotation: entry={self.entry:g} s is too short to reach descent="
                             f"{d:g} m/s without pulling down at 0.9 g or more; need entry >= "
                             f"{1.875 * d / (0.9 * G):.3g} s")
        self._t_flare_len = 2.0 * (self.flare - self.contact) / d
        steady = (self.height - self.flare - 0.5 * d * self.entry) / d
        if steady < 0.0:
            raise ValueError(f"autorotation: height={self.height:g} m leaves no steady descent "
                             f"above flare={self.flare:g} m at descent={d:g} m/s and entry="
                             f"{self.entry:g} s; need height >= "
                             f"{self.flare + 0.5 * d * self.entry:.3g} m")
        self._t_flare = self.hold + self.entry + steady
        self._t_down = self._t_flare + self._t_flare_len
        self.duration = self._t_down + self.settle

    def window(self) -> tuple[float, float]:
        """(cut, end of the flare), s on the reference's clock."""
        return self.hold, self._t_down

    def events(self) -> list[tuple[float, str, float]]:
        """The engine cut at the end of the hover (none with engine=on)."""
        return [] if self.engine == "on" else [(self.hold, p, v) for p, v in ENGINE_OFF]

    def _sample(self, t: np.ndarray) -> RefSample:
        a = _ramp(t, self.hold, self.entry)
        b = _ramp(t, self._t_flare, self._t_flare_len)
        p, v, ac, j = (x - y for x, y in zip(a[:4], b[:4], strict=True))
        shape = np.array([self.speed, 0.0, -self.descent])  # velocity at the steady descent
        pos, vel, acc, jerk = (x[:, None] * shape for x in (p, v, ac, j))
        yaw = np.zeros(len(t))
        quat, rates = flat_attitude(acc, jerk, yaw, yaw)
        return RefSample(t, pos, vel, acc, quat, rates, wrap_angle(yaw))

    def phases(self) -> list[tuple[float, str]]:
        """The cut, the steady descent, the flare and the touchdown point."""
        cut = "engine cut" if self.engine == "off" else "descent (engine on)"
        return [(self.hold, f"autorotation: {cut} at {self.height:g} m"),
                (self.hold + self.entry, f"autorotation: steady descent {self.descent:g} m/s"),
                (self._t_flare, f"autorotation: flare at {self.flare:g} m"),
                (self._t_down, "autorotation: at the ground point")]
