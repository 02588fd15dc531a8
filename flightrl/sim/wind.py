"""Seeded wind models: steady wind, Dryden turbulence and 1-cos discrete gusts (pure numpy).

The environment writes the output of `Wind.step` into JSBSim every control step: the steady part
into `atmosphere/wind-{north,east,down}-fps` and the time-varying part into
`atmosphere/gust-{north,east,down}-fps` (see `enu_to_ned_fps`). JSBSim's own Dryden model is not
used because it scales with airspeed and vanishes at hover.

Spec strings (`make_wind`), components joined with `+`:

- ``calm``: no wind.
- ``steady:speed=3,dir=90``: constant wind, `speed` m/s, `dir` deg (default 0) is the
  meteorological direction the wind comes FROM, clockwise from north. dir=90 is an easterly: the
  air moves toward the west, ENU velocity (-speed, 0, 0). Optional `up` m/s adds a vertical
  component (positive up).
- ``dryden:w20=25,severity=3``: MIL-F-8785C / MIL-HDBK-1797 Dryden translational turbulence.
  `w20` ft/s is the wind speed at 20 ft AGL (as in JSBSim); `severity` is the probability-of-
  exceedance index 1-7 or light (3) / moderate (4) / severe (6). If `w20` is left out it defaults
  to 25 / 50 / 75 ft/s for light / moderate / severe. Below 1000 ft AGL the intensity depends on
  `w20` only (severity matters above 1000 ft, with JSBSim's linear blend between 1000 and 2000 ft
  and the POE table of MIL-F-8785C Fig. 7 above). Low-altitude scales (h in ft, clipped to >= 10):
  L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2, sigma_w = 0.1 w20,
  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4.
  Forming filters (T = L / V): u: sigma sqrt(2T) / (1 + T s); v, w: sigma sqrt(T) (1 + sqrt(3) T s)
  / (1 + T s)^2, discretised exactly (zero-order-hold covariance match) for the dt of each call, so
  the sampled process has the Dryden variance and autocorrelation for any dt; its state is
  normalised so that a change of T (airspeed, altitude) does not change the variance.
  Near hover the convection speed V would go to zero and freeze the process, so
  V = max(airspeed, |mean wind|, vmin) with `vmin` m/s (default 2). At 2 m AGL and V = 2 m/s this
  gives T_u = T_v ~ 11.5 s (a slowly wandering horizontal gust, sigma ~ 1.5 m/s at w20 = 25) and
  T_w ~ 1.5 s (sigma ~ 0.76 m/s). The u axis points downwind along the mean wind; in calm air it
  follows `dir` (deg FROM, default 0). The process starts from its stationary distribution.
- ``breeze:max=6``: a steady wind of random speed, uniform in [0, `max`] m/s, from a uniformly
  random direction, drawn again at every reset (for training robust policies). It is written
  as a gust, so a Dryden term's convection speed does not see it.
- ``p`` on a `breeze` or `dryden` term (e.g. ``dryden:w20=25,severity=3,p=0.5``): the term blows
  in an episode with probability `p` (drawn at every reset; default 1), so that a training
  distribution holds calm episodes too.
- ``gust:speed=4,at=10``: a 1-cos discrete gust of peak `speed` m/s starting at `at` s, from `dir`
  deg (FROM, default 0), rising over `rise` s (default 1), held for `hold` s (default 0), falling
  over `fall` s (default = rise). `up` m/s adds a vertical peak (positive up).

`Wind.step(t, ...)` returns the wind valid at time t, to be held over [t, t + dt): the stochastic
state is then advanced by dt for the next call. All speeds are m/s in ENU.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

FT = 0.3048  # m per ft
_SQRT3 = math.sqrt(3.0)
_NOISE_BLOCK = 2048  # steps of Gaussian noise drawn at a time

SEVERITY_NAMES = {"light": 3, "moderate": 4, "severe": 6}
_W20_OF_SEVERITY = {3: 25.0, 4: 50.0, 6: 75.0}  # ft/s, MIL-F-8785C light/moderate/severe

# MIL-F-8785C Fig. 7 (as tabulated in JSBSim FGWinds): sigma ft/s vs altitude ft, rows = severity 1-7.
_POE_ALT_FT = (500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0, 55000.0,
               65000.0, 75000.0, 80000.0)
_POE_SIGMA_FPS = (
    (3.2, 2.2, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (4.2, 3.6, 3.3, 1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),
    (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),
    (11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1),
    (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
    (18.7, 21.5, 28.4, 30.2, 30.7, 31.0, 25.2, 23.1, 17.5, 10.7, 8.4, 7.2),
)


def _poe_sigma_fps(severity: int, h_ft: float) -> float:
    return float(np.interp(h_ft, _POE_ALT_FT, _POE_SIGMA_FPS[severity - 1]))


def dryden_scales(w20_fps: float, severity: int, altitude_m: float) -> tuple[float, float, float, float]:
    """(sigma_uv, sigma_w) in m/s and (L_uv, L_w) in m of the Dryden model at `altitude_m` AGL.

    Returned as (sigma_uv, sigma_w, L_uv, L_w). Altitude is clipped to >= 10 ft.
    """
    h = max(altitude_m / FT, 10.0)
    if h <= 1000.0:
        k = 0.177 + 0.000823 * h
        l_u, l_w = h / k**1.2, h
        sig_w = 0.1 * w20_fps
        sig_u = sig_w / k**0.4
    elif h <= 2000.0:
        l_u = l_w = 1000.0 + (h - 1000.0) / 1000.0 * 750.0
        lo = 0.1 * w20_fps
        sig_u = sig_w = lo + (h - 1000.0) / 1000.0 * (_poe_sigma_fps(severity, h) - lo)
    else:
        l_u = l_w = 1750.0
        sig_u = sig_w = _poe_sigma_fps(severity, h)
    return sig_u * FT, sig_w * FT, l_u * FT, l_w * FT


def _p_gamma(k: int, x: float) -> float:
    """Regularised lower incomplete gamma P(k, x) = 1 - e^-x sum_{j<k} x^j / j!, accurate near 0."""
    if x < 1.0:
        term = x**k / math.factorial(k)
        total = term
        j = k
        while term > 1e-17 * total:
            j += 1
            term *= x / j
            total += term
        return math.exp(-x) * total
    s, term = 0.0, 1.0
    for j in range(k):
        if j:
            term *= x / j
        s += term
    return 1.0 - math.exp(-x) * s


def _second_order_coeffs(h: float) -> tuple[float, float, float, float, float]:
    """Exact discretisation of x1' = (n - x1)/T, x2' = (x1 - x2)/T over dt = h T, unit-normalised.

    Returns (a, L11, L21, L22, h): transition a [[1, 0], [h, 1]] with a = e^-h and the Cholesky
    factor of the process-noise covariance, for a state whose stationary covariance is
    [[1/2, 1/4], [1/4, 1/4]] whatever T.
    """
    x = 2.0 * h
    q11 = 0.5 * _p_gamma(1, x)
    q12 = 0.25 * _p_gamma(2, x)
    q22 = 0.25 * _p_gamma(3, x)
    l11 = math.sqrt(q11)
    l21 = q12 / l11
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    return math.exp(-h), l11, l21, l22, h


@dataclass(frozen=True)
class WindEvent:
    """A discrete wind event for logging: times in s, peak speed in m/s, `dir_deg` FROM north."""

    kind: str
    t_start: float
    t_peak: float
    t_end: float
    peak_mps: float
    dir_deg: float


def _fmt(v: float | str) -> str:
    """A value as the canonical spec writes it: no "+" (which separates terms), e.g. 1e16."""
    if isinstance(v, str):
        return v
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else repr(float(v)).replace("e+", "e")


# A "+" separates terms, except the exponent sign of a number such as 1e+16.
_TERMS = re.compile(r"(?<![0-9.][eE])\+|\+(?![0-9])")


def _from_dir_unit(dir_deg: float) -> tuple[float, float]:
    """ENU (east, north) unit vector of the air motion for a wind coming FROM `dir_deg`."""
    d = math.radians(dir_deg)
    return -math.sin(d), -math.cos(d)


class _Component:
    """One `+`-separated term of a wind spec."""

    name = ""
    params: dict[str, str] = {}  # name -> short doc, for error messages
    required: tuple[str, ...] = ()
    stochastic = False

    def __init__(self, given: dict[str, float | str]):
        self.given = given
        self.p = float(given.get("p", 1.0))
        if not 0.0 <= self.p <= 1.0:
            raise ValueError(f"{self.name}: p={self.p} must be in [0, 1] (the chance it blows)")
        self.active = True  # this episode (drawn at reset when p < 1)

    @property
    def spec(self) -> str:
        if not self.given:
            return self.name
        return self.name + ":" + ",".join(f"{k}={_fmt(v)}" for k, v in self.given.items())

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def mean(self) -> tuple[float, float, float]:
        return 0.0, 0.0, 0.0

    def gust(self, t: float, dt: float, alt: float, airspeed: float,
             mean: tuple[float, float, float]) -> tuple[float, float, float]:
        return 0.0, 0.0, 0.0

    def events(self) -> list[WindEvent]:
        return []


class _Calm(_Component):
    name = "calm"
    params = {}


class _Steady(_Component):
    name = "steady"
    params = {"speed": "m/s", "dir": "deg FROM, clockwise from north (default 0)",
              "up": "m/s vertical, positive up (default 0)"}
    required = ("speed",)

    def __init__(self, given):
        super().__init__(given)
        speed, d, up = float(given["speed"]), float(given.get("dir", 0.0)), float(given.get("up", 0.0))
        if speed < 0:
            raise ValueError(f"steady: speed={speed} must be >= 0 m/s (use dir to reverse it)")
        ex, ny = _from_dir_unit(d)
        self._mean = (speed * ex, speed * ny, up)

    def mean(self):
        return self._mean


class _Gust(_Component):
    name = "gust"
    params = {"speed": "peak m/s", "at": "start time s (default 0)",
              "dir": "deg FROM, clockwise from north (default 0)", "rise": "s (default 1)",
              "hold": "s (default 0)", "fall": "s (default = rise)",
              "up": "peak m/s vertical, positive up (default 0)"}
    required = ("speed",)

    def __init__(self, given):
        super().__init__(given)
        self.speed = float(given["speed"])
        self.at = float(given.get("at", 0.0))
        self.dir = float(given.get("dir", 0.0))
        self.rise = float(given.get("rise", 1.0))
        self.hold = float(given.get("hold", 0.0))
        self.fall = float(given.get("fall", self.rise))
        self.up = float(given.get("up", 0.0))
        for key in ("rise", "fall"):
            if getattr(self, key) <= 0:
                raise ValueError(f"gust: {key}={getattr(self, key)} must be > 0 s")
        if self.hold < 0 or self.speed < 0:
            raise ValueError(f"gust: speed={self.speed} and hold={self.hold} must be >= 0")
        ex, ny = _from_dir_unit(self.dir)
        self._peak = (self.speed * ex, self.speed * ny, self.up)
        self._t_hold = self.at + self.rise
        self._t_fall = self._t_hold + self.hold
        self._t_end = self._t_fall + self.fall

    def profile(self, t: float) -> float:
        """1-cos shape factor in [0, 1] at time t (s)."""
        if t <= self.at or t >= self._t_end:
            return 0.0
        if t < self._t_hold:
            return 0.5 * (1.0 - math.cos(math.pi * (t - self.at) / self.rise))
        if t <= self._t_fall:
            return 1.0
        return 0.5 * (1.0 + math.cos(math.pi * (t - self._t_fall) / self.fall))

    def gust(self, t, dt, alt, airspeed, mean):
        f = self.profile(t)
        if f == 0.0:
            return 0.0, 0.0, 0.0
        px, py, pz = self._peak
        return f * px, f * py, f * pz

    def events(self):
        return [WindEvent("gust", self.at, self._t_hold, self._t_end,
                          math.hypot(self.speed, self.up), self.dir)]


class _Breeze(_Component):
    name = "breeze"
    params = {"max": "m/s, the highest speed drawn",
              "p": "probability that it blows in an episode (default 1)"}
    required = ("max",)
    stochastic = True

    def __init__(self, given):
        super().__init__(given)
        self.max = float(given["max"])
        if self.max < 0:
            raise ValueError(f"breeze: max={self.max} must be >= 0 m/s")
        self._v = (0.0, 0.0, 0.0)

    def reset(self, rng):
        speed, heading = rng.uniform(0.0, self.max), rng.uniform(0.0, 2.0 * math.pi)
        self._v = (speed * math.cos(heading), speed * math.sin(heading), 0.0)

    def gust(self, t, dt, alt, airspeed, mean):
        return self._v


class _Dryden(_Component):
    name = "dryden"
    params = {"w20": "ft/s wind at 20 ft AGL (default from severity name)",
              "severity": "1-7 or light/moderate/severe (default light)",
              "vmin": "m/s convection-speed floor near hover (default 2)",
              "dir": "deg FROM for the u axis in calm air (default 0)",
              "p": "probability that it blows in an episode (default 1)"}
    stochastic = True

    def __init__(self, given):
        super().__init__(given)
        sev = given.get("severity", "light")
        if isinstance(sev, str):
            if sev not in SEVERITY_NAMES:
                raise ValueError(f"dryden: severity={sev!r}; valid: 1-7 or {sorted(SEVERITY_NAMES)}")
            sev = SEVERITY_NAMES[sev]
        if float(sev) != int(sev) or not 1 <= int(sev) <= 7:
            raise ValueError(f"dryden: severity={sev}; valid: 1-7 or {sorted(SEVERITY_NAMES)}")
        self.severity = int(sev)
        if "w20" in given:
            self.w20 = float(given["w20"])
        elif self.severity in _W20_OF_SEVERITY:
            self.w20 = _W20_OF_SEVERITY[self.severity]
        else:
            raise ValueError(f"dryden: severity={self.severity} has no default w20; give w20= (ft/s)")
        if self.w20 < 0:
            raise ValueError(f"dryden: w20={self.w20} must be >= 0 ft/s")
        self.vmin = float(given.get("vmin", 2.0))
        if self.vmin <= 0:
            raise ValueError(f"dryden: vmin={self.vmin} must be > 0 m/s")
        self._calm_dir = _from_dir_unit(float(given.get("dir", 0.0)))
        self._rng: np.random.Generator | None = None
        self._key: tuple[float, float, float] | None = None

    def reset(self, rng):
        self._rng = rng
        self._noise: list[float] = []
        self._i = 0
        n = self._rng.standard_normal(5)
        # Stationary start: u ~ N(0, 1); (x1, x2) ~ N(0, [[1/2, 1/4], [1/4, 1/4]]).
        c11, c21, c22 = math.sqrt(0.5), math.sqrt(0.5) / 2.0, math.sqrt(0.125)
        self._xu = float(n[0])
        self._v1, self._v2 = c11 * n[1], c21 * n[1] + c22 * n[2]
        self._w1, self._w2 = c11 * n[3], c21 * n[3] + c22 * n[4]
        self._v1, self._v2, self._w1, self._w2 = map(float, (self._v1, self._v2, self._w1, self._w2))
        self._key = None

    def _coeffs(self, dt: float, alt: float, v: float):
        key = (dt, alt if alt > 10.0 * FT else 0.0, v)  # below 10 ft the scales are clipped
        if key != self._key:
            sig_u, sig_w, l_u, l_w = dryden_scales(self.w20, self.severity, alt)
            hu, hw = dt * v / l_u, dt * v / l_w
            au = math.exp(-hu)
            self._c = (sig_u, sig_w, au, math.sqrt(-math.expm1(-2.0 * hu)),
                       _second_order_coeffs(hu), _second_order_coeffs(hw))
            self._key = key
        return self._c

    def gust(self, t, dt, alt, airspeed, mean):
        if self._rng is None:
            raise RuntimeError("dryden wind: call reset(rng) before step()")
        mx, my, mz = mean
        mh = math.hypot(mx, my)
        v = max(airspeed, math.sqrt(mh * mh + mz * mz), self.vmin)
        sig_u, sig_w, au, bu, cv, cw = self._coeffs(dt, alt, v)
        gu = sig_u * self._xu
        gv = sig_u * (_SQRT3 * self._v1 + (1.0 - _SQRT3) * self._v2)
        gw = sig_w * (_SQRT3 * self._w1 + (1.0 - _SQRT3) * self._w2)
        # Advance the filters by dt for the next call.
        i = self._i
        if i + 5 > len(self._noise):
            self._noise = self._rng.standard_normal(5 * _NOISE_BLOCK).tolist()
            i = 0
        n = self._noise
        self._i = i + 5
        self._xu = au * self._xu + bu * n[i]
        a, l11, l21, l22, h = cv
        x1 = self._v1
        self._v1 = a * x1 + l11 * n[i + 1]
        self._v2 = a * (h * x1 + self._v2) + l21 * n[i + 1] + l22 * n[i + 2]
        a, l11, l21, l22, h = cw
        x1 = self._w1
        self._w1 = a * x1 + l11 * n[i + 3]
        self._w2 = a * (h * x1 + self._w2) + l21 * n[i + 3] + l22 * n[i + 4]
        if mh > 0.1:
            dx, dy = mx / mh, my / mh
        else:
            dx, dy = self._calm_dir
        return gu * dx - gv * dy, gu * dy + gv * dx, gw


_MODELS: dict[str, type[_Component]] = {c.name: c for c in (_Calm, _Steady, _Breeze, _Dryden, _Gust)}


class Wind:
    """A sum of wind components; build it with `make_wind(spec)`."""

    def __init__(self, components: list[_Component]):
        self.components = tuple(components)
        self._means = [c for c in self.components if isinstance(c, _Steady)]
        self._gusts = [c for c in self.components if type(c).gust is not _Component.gust]
        self._stochastic = [c for c in self.components if c.stochastic]
        mx = my = mz = 0.0
        for c in self._means:
            x, y, z = c.mean()
            mx, my, mz = mx + x, my + y, mz + z
        self._mean = (mx, my, mz)

    @property
    def spec(self) -> str:
        """Canonical spec string; `make_wind(w.spec)` rebuilds the same model."""
        return "+".join(c.spec for c in self.components)

    @property
    def is_calm(self) -> bool:
        """True when every component is calm: the env then skips writing wind to JSBSim."""
        return not (self._means or self._gusts)

    @property
    def mean_enu(self) -> np.ndarray:
        """Steady wind, ENU m/s."""
        return np.array(self._mean)

    @property
    def events(self) -> list[WindEvent]:
        """Discrete events (gusts) sorted by start time, for logging and recovery metrics."""
        return sorted((e for c in self.components for e in c.events()), key=lambda e: e.t_start)

    def reset(self, rng: np.random.Generator | int | None = None) -> None:
        """Re-seed and restart every stochastic component; each gets its own child stream."""
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        for c in self._stochastic:
            c.reset(np.random.default_rng(int(rng.integers(2**63))))
            if c.p < 1.0:  # no draw at p = 1: the streams of specs without p stay the same
                c.active = bool(rng.uniform() < c.p)

    def step(self, t: float, dt: float, altitude_m: float, airspeed_mps: float
             ) -> tuple[np.ndarray, np.ndarray]:
        """(mean_enu, gust_enu) in m/s valid at time t (s), held over [t, t + dt).

        `altitude_m` is the height above ground, `airspeed_mps` the true airspeed magnitude.
        """
        mean = self._mean
        gx = gy = gz = 0.0
        for c in self._gusts:
            if not c.active:
                continue
            x, y, z = c.gust(t, dt, altitude_m, airspeed_mps, mean)
            gx += x
            gy += y
            gz += z
        return np.array(mean), np.array((gx, gy, gz))

    def __repr__(self) -> str:
        return f"Wind({self.spec!r})"


def _parse_value(model: str, key: str, raw: str) -> float | str:
    if model == "dryden" and key == "severity" and raw.lower() in SEVERITY_NAMES:
        return raw.lower()
    try:
        v = float(raw)
    except ValueError:
        raise ValueError(f"{model}: {key}={raw!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{model}: {key}={raw!r} must be finite")
    return v


def make_wind(spec: str) -> Wind:
    """Parse a wind spec such as ``steady:speed=3,dir=90+dryden:w20=25,severity=3+gust:speed=4,at=10``.

    See the module docstring for the models and their parameters; raises ValueError naming the bad
    model or parameter and listing the valid ones.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"wind spec {spec!r} is empty; valid models: {sorted(_MODELS)}")
    comps: list[_Component] = []
    for term in _TERMS.split(spec.replace(" ", "")):
        name, _, body = term.partition(":")
        name = name.lower()
        if name not in _MODELS:
            raise ValueError(f"unknown wind model {name!r} in {spec!r}; valid models: {sorted(_MODELS)}")
        cls = _MODELS[name]
        given: dict[str, float | str] = {}
        for item in filter(None, body.split(",")):
            key, eq, raw = item.partition("=")
            key = key.lower()
            if key not in cls.params:
                valid = ", ".join(f"{k} ({d})" for k, d in cls.params.items()) or "none"
                raise ValueError(f"{name}: unknown parameter {key!r}; valid: {valid}")
            if not eq or not raw:
                raise ValueError(f"{name}: parameter {key!r} needs a value ({key}=...)")
            if key in given:
                raise ValueError(f"{name}: parameter {key!r} given twice")
            given[key] = _parse_value(name, key, raw)
        missing = [k for k in cls.required if k not in given]
        if missing:
            raise ValueError(f"{name}: missing required parameter(s) {missing}; valid: {list(cls.params)}")
        comps.append(cls(given))
    return Wind(comps)


def enu_to_ned_fps(v_enu: np.ndarray) -> tuple[float, float, float]:
    """(north, east, down) in ft/s of an ENU velocity in m/s, for JSBSim's wind/gust properties."""
    return float(v_enu[1]) / FT, float(v_enu[0]) / FT, -float(v_enu[2]) / FT
