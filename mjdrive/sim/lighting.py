"""Lighting conditions for the generalisation protocol: headlight, sun, sky and fog.

    from mjdrive.sim.lighting import lighting
    light = lighting("dusk")                 # or "default", "noon", "overcast"
    light = lighting("random", rng=7)        # drawn from RANDOM_RANGES, same seed -> same Lighting
    ...
    light.apply(model)                       # before each frame: the model is shared
    light.apply_renderer(renderer)           # fog switch and fog distances of this renderer
    renderer.update_scene(data, camera=...)
    renderer.render()

"default" is the look the world XML compiles to (`mjdrive.sim.world.build_world_xml`,
`mjdrive.sim.town.mjcf.build_town_mjcf`), exactly: applying it restores every value another
preset changed. Compiled models are shared between environments of one process
(`mjdrive.sim.world.compiled_model` is cached), so a lighting is applied to the model right before
each render and sets every value it touches; `apply` costs about 10 microseconds and
`apply_renderer` about 3 when the fog is unchanged (2 busy CPU cores).

Where MuJoCo keeps each value, and so what a caller must do (MuJoCo 3.x / 4.0, classic OpenGL
renderer):

- headlight, sun colour, sky material: read from the MjModel by `mjv_updateScene`
  (`Renderer.update_scene`); `apply(model)` before it is enough.
- sun direction: `mjv_updateScene` reads the world-frame `data.light_xdir`, which `mj_camlight`
  (part of `mj_forward`, and of `sensors.StateMirror.update`) computes from `model.light_dir`.
  Apply before that, or pass `data` to `apply` and it writes `light_xdir` too.
- fog on/off: a flag of the MjvScene. `mjv_updateScene` does not reset `scene.flags` (checked:
  they are only set by mjv_makeScene / mjv_defaultScene, and `Renderer.render` restores any it
  changes), so setting it once per renderer would do; `apply_scene` sets it anyway, cheaply.
- fog start, end and colour: `mjr_makeContext` copies `model.vis.map.fogstart/fogend`
  (multiples of `model.stat.extent`) and `model.vis.rgba.fog` into the rendering context and
  into OpenGL state once, when the renderer is created; later changes to the model are not
  seen by that renderer. `apply_renderer` therefore writes them into the renderer's context
  (`MjrContext.fogStart/fogEnd/fogRGBA`, which `mjr_render` reads back for the fog colour) and
  into OpenGL (`glFog`, through PyOpenGL, a MuJoCo dependency), only when they changed.
  `apply(model)` still writes them into the model, so a renderer created later starts with them.
  It also switches the context to the signed eye-plane fog distance (GL_NV_fog_distance, in
  Mesa and NVIDIA's drivers): OpenGL's default |z| came out wrong on triangles reaching behind
  the camera, fogging the road at the car's wheels (see `_signed_fog_distance`).

Not touched (the same in every lighting): the headlight's specular (0), the sun's specular
(0.1) and shadows (off), every other material.
"""

from __future__ import annotations

import dataclasses
import math
import weakref

import numpy as np

from mjdrive.utils.errors import UnknownNameError, UsageError
from mjdrive.utils.interrupt import raise_if_stopping

LIGHTINGS = ("default", "noon", "dusk", "overcast", "random")

SUN = "sun"  # the directional light of the town MJCF (a world-body light: its dir is world frame)
SKY = "sky"  # the material of the inward-facing sky box

Rgb = tuple[float, float, float]
Rgba = tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class Lighting:
    """One lighting condition. Colours are linear 0..1 factors, as in MJCF."""

    name: str = "default"
    """The preset this came from ("default", "noon", "dusk", "overcast", "random"), or a user's
    label; informative only."""
    headlight_ambient: Rgb = (0.45, 0.45, 0.45)
    """Ambient light of the headlight (MuJoCo's `visual/headlight ambient`): lights every
    surface evenly, the main fill light of the scene."""
    headlight_diffuse: Rgb = (0.35, 0.35, 0.35)
    """Diffuse light of the headlight, a directional light along each camera's view: brightens
    surfaces that face the camera."""
    sun_diffuse: Rgb = (0.75, 0.75, 0.72)
    """Diffuse colour of the `sun` directional light (0 0 0: no direct sun)."""
    sun_direction: tuple[float, float, float] = (-0.3, -0.4, -1.0)
    """Direction the sunlight travels, world frame (z up; so z < 0 for a sun above the
    horizon), any length: it is normalised as MuJoCo's compiler does."""
    sky_rgba: Rgba = (0.50, 0.66, 0.88, 1.0)
    """Colour of the `sky` material (the sky box)."""
    sky_emission: float = 0.75
    """Emission of the `sky` material: the sky's own glow, as a multiple of its colour (it is
    lit by the headlight and the sun on top)."""
    fog: bool = False
    """Linear distance fog on or off (the scene's mjRND_FOG flag)."""
    fog_start_m: float = 120.0
    """Distance from the camera, metres along its view axis (OpenGL fragment depth), where fog
    starts to blend in. Default: MuJoCo's default fogstart, 3 x the model extent of 40 m."""
    fog_end_m: float = 400.0
    """Distance, metres, beyond which everything is the fog colour. Default: MuJoCo's fogend,
    10 x extent."""
    fog_rgba: Rgba = (0.0, 0.0, 0.0, 1.0)
    """Fog colour, unlit: a fully fogged surface shows exactly this (MuJoCo's
    `visual/rgba fog`; default black)."""

    def __post_init__(self):
        def vec(field, n):
            value = getattr(self, field)
            try:
                out = tuple(float(v) for v in value)
            except TypeError:
                raise UsageError(f"Lighting.{field} must be {n} numbers, got {value!r}") from None
            if len(out) != n or not all(math.isfinite(v) for v in out):
                raise UsageError(f"Lighting.{field} must be {n} finite numbers, got {value!r}")
            object.__setattr__(self, field, out)
            return out

        for field in ("headlight_ambient", "headlight_diffuse", "sun_diffuse"):
            if min(vec(field, 3)) < 0:
                raise UsageError(f"Lighting.{field} must not be negative, got {getattr(self, field)}")
        for field in ("sky_rgba", "fog_rgba"):
            if not all(0.0 <= v <= 1.0 for v in vec(field, 4)):
                raise UsageError(f"Lighting.{field} must lie in [0, 1], got {getattr(self, field)}")
        d = vec("sun_direction", 3)
        if math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) < 1e-9:
            raise UsageError("Lighting.sun_direction must not be zero")
        for field in ("sky_emission", "fog_start_m", "fog_end_m"):
            object.__setattr__(self, field, float(getattr(self, field)))
        if not self.sky_emission >= 0 or not math.isfinite(self.sky_emission):
            raise UsageError(f"Lighting.sky_emission must be >= 0, got {self.sky_emission}")
        if not (0.0 <= self.fog_start_m < self.fog_end_m < math.inf):
            raise UsageError("Lighting needs 0 <= fog_start_m < fog_end_m, "
                             f"got {self.fog_start_m}, {self.fog_end_m}")
        object.__setattr__(self, "fog", bool(self.fog))
        object.__setattr__(self, "name", str(self.name))
        # values in the form apply() writes them, computed once
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])  # as mjuu_normvec
        unit = (d[0] / n, d[1] / n, d[2] / n)
        object.__setattr__(self, "_sun_dir", np.array(unit))
        # what mj_camlight makes of it for a world-body light: identity rotation, then
        # mju_normalize3 (multiplies by the reciprocal norm)
        inv = 1.0 / math.sqrt(unit[0] * unit[0] + unit[1] * unit[1] + unit[2] * unit[2])
        object.__setattr__(self, "_sun_xdir", np.array([unit[0] * inv, unit[1] * inv, unit[2] * inv]))
        object.__setattr__(self, "_fog_rgba", np.array(self.fog_rgba, dtype=np.float32))
        for field in ("headlight_ambient", "headlight_diffuse", "sun_diffuse", "sky_rgba"):
            object.__setattr__(self, "_" + field, np.array(getattr(self, field), dtype=np.float32))

    # -- applying --------------------------------------------------------------------------
    def apply(self, model, data=None) -> None:
        """Write this lighting into a mujoco.MjModel built from the world XML (every value it
        touches, so it undoes any other lighting). With `data` (an MjData of the model), the
        sun's world direction `data.light_xdir` is written too, for callers that run
        mj_camlight / mj_forward before applying."""
        t = _targets(model)
        t.ambient[:] = self._headlight_ambient
        t.diffuse[:] = self._headlight_diffuse
        if t.sun >= 0:
            t.light_diffuse[t.sun] = self._sun_diffuse
            t.light_dir[t.sun] = self._sun_dir
            if data is not None:
                data.light_xdir[t.sun] = self._sun_xdir  # as mj_camlight computes it
        if t.sky >= 0:
            t.mat_rgba[t.sky] = self._sky_rgba
            t.mat_emission[t.sky] = self.sky_emission
        t.map.fogstart = self.fog_start_m / t.extent
        t.map.fogend = self.fog_end_m / t.extent
        t.fog_rgba[:] = self._fog_rgba

    def apply_scene(self, scene) -> None:
        """Set the fog flag of a mujoco.MjvScene (e.g. `renderer.scene`). mjv_updateScene
        leaves scene flags alone, so this need not follow every update_scene; it is cheap."""
        scene.flags[_fog_flag()] = self.fog

    def apply_renderer(self, renderer) -> None:
        """Fog for one mujoco.Renderer: the scene flag (apply_scene) and the fog distances and
        colour held by its rendering context, which MuJoCo copies from the model only when the
        renderer is created. OpenGL is called only when they differ from the last ones this
        module gave that context (a dictionary look-up otherwise)."""
        self.apply_scene(renderer.scene)
        context = getattr(renderer, "_mjr_context", None)
        if context is None:
            raise UsageError("apply_renderer needs an open mujoco.Renderer")
        key = (self.fog_start_m, self.fog_end_m, self.fog_rgba)
        state = _CONTEXT_FOG.get(context)
        if state is not None and state[0] == key:
            return
        from OpenGL import GL

        gl_context = getattr(renderer, "_gl_context", None)
        if gl_context is not None:
            gl_context.make_current()
        signed = _signed_fog_distance(GL) if state is None else state[1]
        extent = _targets(renderer.model).extent
        # as mjr_makeContext computes them: (float)(m->stat.extent * m->vis.map.fogstart),
        # fogstart a float32, the product in double
        start = float(np.float32(float(np.float32(self.fog_start_m / extent)) * extent))
        end = float(np.float32(float(np.float32(self.fog_end_m / extent)) * extent))
        context.fogStart, context.fogEnd = start, end
        context.fogRGBA[:] = self._fog_rgba  # mjr_render restores the fog colour from here
        sign = -1.0 if signed else 1.0  # signed eye-plane distance is negative in front
        GL.glFogf(GL.GL_FOG_START, sign * start)
        GL.glFogf(GL.GL_FOG_END, sign * end)
        GL.glFogfv(GL.GL_FOG_COLOR, self._fog_rgba)
        _CONTEXT_FOG[context] = (key, signed)

    # -- records ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain JSON types only (str, bool, float, lists), for results files."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = [float(v) for v in value] if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Lighting":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise UsageError(f"unknown Lighting fields {unknown}; known: {sorted(known)}")
        return cls(**data)


# -- presets ------------------------------------------------------------------------------------

PRESETS: dict[str, Lighting] = {
    # the world XML as compiled: the look every earlier result was produced with
    "default": Lighting(),
    # bright, high sun (about 70 degrees up), deeper blue sky, clear air
    "noon": Lighting(
        name="noon",
        headlight_ambient=(0.50, 0.50, 0.50),
        headlight_diffuse=(0.30, 0.30, 0.30),
        sun_diffuse=(1.00, 0.98, 0.92),
        sun_direction=(-0.15, -0.20, -0.75),
        sky_rgba=(0.30, 0.50, 0.85, 1.0),
        sky_emission=0.45,
        fog=False,
    ),
    # low warm sun (about 12 degrees up, from the west-south-west), dim fill light,
    # orange-pink sky and a light haze of the same colour
    "dusk": Lighting(
        name="dusk",
        headlight_ambient=(0.22, 0.19, 0.20),
        headlight_diffuse=(0.20, 0.17, 0.17),
        sun_diffuse=(0.80, 0.45, 0.25),
        sun_direction=(0.90, 0.35, -0.20),
        sky_rgba=(0.88, 0.52, 0.45, 1.0),
        sky_emission=0.50,
        fog=True,
        fog_start_m=60.0,
        fog_end_m=700.0,
        fog_rgba=(0.62, 0.44, 0.42, 1.0),
    ),
    # no direct sun (a weak overhead diffuse for some shape), strong flat fill light,
    # grey sky, grey fog
    "overcast": Lighting(
        name="overcast",
        headlight_ambient=(0.62, 0.62, 0.63),
        headlight_diffuse=(0.12, 0.12, 0.12),
        sun_diffuse=(0.15, 0.15, 0.15),
        sun_direction=(0.0, 0.0, -1.0),
        sky_rgba=(0.55, 0.56, 0.58, 1.0),
        sky_emission=0.55,
        fog=True,
        fog_start_m=10.0,
        fog_end_m=200.0,
        fog_rgba=(0.68, 0.69, 0.70, 1.0),
    ),
}

# Ranges of "random", each drawn uniformly and independently, in this order (every draw is
# made, fog or not, so a seed's stream does not depend on earlier outcomes):
RANDOM_RANGES = {
    "ambient": (0.20, 0.60),        # headlight ambient, grey: (a, a, a)
    "headlight": (0.10, 0.40),      # headlight diffuse, grey: (h, h, h)
    "sun_intensity": (0.10, 1.00),  # sun diffuse = intensity * tint
    "warmth": (0.00, 1.00),         # 0: white sun (1, 1, 0.95) and blue sky; 1: orange sun
                                    # (1, 0.55, 0.30) and orange-pink sky
    "sun_elevation_deg": (10.0, 80.0),
    "sun_azimuth_deg": (0.0, 360.0),
    "greyness": (0.00, 1.00),       # sky blended from its warmth colour towards grey
    "sky_emission": (0.45, 0.90),
    "fog": (0.00, 1.00),            # fog on when the draw is below FOG_PROBABILITY
    "fog_start_m": (10.0, 150.0),
    "fog_depth_m": (100.0, 800.0),  # fog_end_m = fog_start_m + depth
    "fog_shade": (0.80, 1.00),      # fog rgb = clip(sky rgb * (emission + ambient), 0, 1) * shade
}
FOG_PROBABILITY = 0.5
_SUN_WHITE, _SUN_WARM = np.array([1.0, 1.0, 0.95]), np.array([1.0, 0.55, 0.30])
_SKY_BLUE, _SKY_WARM, _SKY_GREY = (np.array([0.50, 0.66, 0.88]), np.array([0.88, 0.52, 0.45]),
                                   np.array([0.60, 0.61, 0.63]))


def _generator(rng):
    if isinstance(rng, (np.random.Generator, np.random.RandomState)):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)  # None: fresh entropy, not reproducible
    raise UsageError("rng must be a numpy Generator, RandomState, int seed or None, "
                     f"got {type(rng).__name__}")


def random_lighting(rng=None) -> Lighting:
    """A Lighting drawn from RANDOM_RANGES with `rng` (numpy Generator, RandomState, or an int
    seed for numpy.random.default_rng; None draws fresh entropy)."""
    g = _generator(rng)
    u = {k: float(g.uniform(lo, hi)) for k, (lo, hi) in RANDOM_RANGES.items()}
    w, grey = u["warmth"], u["greyness"]
    el, az = math.radians(u["sun_elevation_deg"]), math.radians(u["sun_azimuth_deg"])
    sun = u["sun_intensity"] * (_SUN_WHITE + w * (_SUN_WARM - _SUN_WHITE))
    sky = _SKY_BLUE + w * (_SKY_WARM - _SKY_BLUE)
    sky = sky + grey * (_SKY_GREY - sky)
    fog_rgb = np.clip(sky * (u["sky_emission"] + u["ambient"]), 0.0, 1.0) * u["fog_shade"]
    r = lambda v: tuple(round(float(x), 6) for x in v)  # noqa: E731  (tidy numbers in records)
    return Lighting(
        name="random",
        headlight_ambient=r([u["ambient"]] * 3),
        headlight_diffuse=r([u["headlight"]] * 3),
        sun_diffuse=r(sun),
        sun_direction=r([-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el)]),
        sky_rgba=r(sky) + (1.0,),
        sky_emission=round(u["sky_emission"], 6),
        fog=u["fog"] < FOG_PROBABILITY,
        fog_start_m=round(u["fog_start_m"], 3),
        fog_end_m=round(u["fog_start_m"] + u["fog_depth_m"], 3),
        fog_rgba=r(fog_rgb) + (1.0,),
    )


def lighting(name, rng=None) -> Lighting:
    """The Lighting called `name` (one of LIGHTINGS); "random" draws one with `rng` (see
    random_lighting). A Lighting passes through unchanged."""
    if isinstance(name, Lighting):
        return name
    if name == "random":
        return random_lighting(rng)
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise UnknownNameError(f"unknown lighting {name!r}; known: {', '.join(LIGHTINGS)}") from None


# -- per-model targets ----------------------------------------------------------------------------

class _Targets:
    """Views into one MjModel's arrays that apply() writes, and the ids of the sun and sky."""

    __slots__ = ("ambient", "diffuse", "light_diffuse", "light_dir", "mat_rgba", "mat_emission",
                 "map", "fog_rgba", "extent", "sun", "sky", "__weakref__")

    def __init__(self, model):
        import mujoco

        self.sun = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, SUN)
        self.sky = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, SKY)
        self.ambient = model.vis.headlight.ambient
        self.diffuse = model.vis.headlight.diffuse
        self.light_diffuse, self.light_dir = model.light_diffuse, model.light_dir
        self.mat_rgba, self.mat_emission = model.mat_rgba, model.mat_emission
        self.map = model.vis.map
        self.fog_rgba = model.vis.rgba.fog
        self.extent = float(model.stat.extent)


_TARGETS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
# per MjrContext: ((fog_start_m, fog_end_m, fog_rgba) last written into it and its OpenGL
# state, whether the signed fog distance is in use)
_CONTEXT_FOG: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_FOG_DISTANCE_MODE_NV = 0x855A


def _signed_fog_distance(GL) -> bool:
    """Switch the current OpenGL context to the signed eye-plane fog distance where it can
    (GL_NV_fog_distance: Mesa, NVIDIA); True if it did.

    OpenGL's default fog distance is |z| in eye space, computed per vertex and interpolated:
    on a triangle that reaches behind the camera (the long road and sidewalk triangles do) the
    interpolated |z| is far too large, and the road at the car's wheels came out fogged. The
    signed z is linear over a triangle, so its interpolation is exact; it is negative in front
    of the camera, so the fog start and end are given negated."""
    for _ in range(16):  # clear stale errors: PyOpenGL raises on any after a call
        if GL.glGetError() == GL.GL_NO_ERROR:
            break
    try:
        extensions = GL.glGetString(GL.GL_EXTENSIONS) or b""
    except Exception:  # a core profile has no GL_EXTENSIONS string; MuJoCo needs compatibility
        raise_if_stopping()
        return False
    if b"GL_NV_fog_distance" not in extensions.split():
        return False
    try:
        GL.glFogi(_FOG_DISTANCE_MODE_NV, GL.GL_EYE_PLANE)
    except Exception:
        raise_if_stopping()
        return False
    return True
_FOG_FLAG: list[int] = []


def _fog_flag() -> int:
    if not _FOG_FLAG:
        import mujoco

        _FOG_FLAG.append(int(mujoco.mjtRndFlag.mjRND_FOG))
    return _FOG_FLAG[0]


def _targets(model) -> _Targets:
    try:
        return _TARGETS[model]
    except KeyError:
        t = _TARGETS[model] = _Targets(model)
        return t
