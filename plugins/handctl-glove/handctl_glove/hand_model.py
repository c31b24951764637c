"""A simulated human hand wearing the flex-sensor glove: joint bends from grasp geometry, and
the voltages the glove's five sensors would read.

There are no real glove recordings in this project, so this model stands in for a wearer.
It is geometry, not a fit to any classifier:

* **Hand.** Each digit is a planar chain of phalanges (proximal -> distal) hinged at its
  joints. Segment lengths are fractions of the wearer's hand length (Buchholz, Armstrong and
  Goldstein 1992, *Anthropometric data for describing the kinematics of the human hand*);
  joint flexion ranges are typical active ranges (MCP 90, PIP 105, DIP 80 degrees; thumb
  MCP 55, IP 80). Fingers sit side by side across the palm, ``spacing_mm`` apart.
* **Grasp** (the source's *Method 4*: fingers kept parallel, no abduction, palm against the
  object). A digit is a tube of radius t (its half depth) round its bone axis, and in each
  digit's plane the axis may not enter a circle: the object inflated by t. A cylinder lying
  across the palm gives every finger its length reaches the circle of radius r + t; a
  sphere gives a finger at lateral offset y from its centre the slice of the inflated
  sphere, radius sqrt((r + t)^2 - y^2), about the same centre, so the outer fingers reach
  further round a smaller circle, and only a finger more than r + t from the ball (or past
  a short cylinder's end) touches nothing. The digit closes knuckle first (MCP turns, the
  rest straight, until the digit meets the circle or the joint its range), then the
  middle and tip joints together (DIP at :data:`DIP_PER_PIP` of PIP) until a distal
  phalanx meets it too. A digit that touches nothing curls to the wearer's relaxed-fist
  fraction. Then the wearer squeezes a few degrees past contact (soft tissue gives).
* **Sensor.** A resistive flex strip over the back of the digit: its resistance rises with
  the total bend it spans, R = R_flat * (1 + s * bend / 90 deg) (Spectra Symbol 2.2 in
  strip: R_flat 25 kOhm +/- 30 %), read through a divider to ``r_fixed_ohm`` at ``vcc_v``:
  V = Vcc * R / (R + R_fixed), sampled by a 10-bit ADC with electrical noise. Where a strip
  sits on the glove decides how much of the knuckle (MCP) and fingertip (DIP) bend it sees.
* **Wearers** differ in hand size, strip placement, strip tolerance, how tightly they
  squeeze, where they hold the object and how far their free fingers curl; every grasp
  also varies (placement, palm gap, joint scatter, noise).

Angles in degrees, lengths in millimetres, voltages in volts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")

# Segment lengths as fractions of hand length (wrist crease to middle fingertip), Buchholz
# et al. 1992, proximal to distal. The thumb's metacarpal is not under the strip: omitted.
_SEGMENT_RATIOS: dict[str, tuple[float, ...]] = {
    "thumb": (0.196, 0.158),
    "index": (0.245, 0.143, 0.097),
    "middle": (0.266, 0.170, 0.108),
    "ring": (0.244, 0.165, 0.107),
    "pinky": (0.204, 0.117, 0.093),
}
# Active flexion range per joint (deg): MCP, PIP, DIP; thumb MCP, IP.
_JOINT_MAX_DEG: dict[str, tuple[float, ...]] = {
    "thumb": (55.0, 80.0),
    "index": (90.0, 105.0, 80.0),
    "middle": (90.0, 105.0, 80.0),
    "ring": (90.0, 105.0, 80.0),
    "pinky": (90.0, 105.0, 80.0),
}
# Lateral position across the palm in finger spacings from the palm centre (between middle
# and ring). The thumb opposes the index and middle, so its plane is at -1.
_LATERAL_SPACINGS: dict[str, float] = {
    "thumb": -1.0,
    "index": -1.5,
    "middle": -0.5,
    "ring": 0.5,
    "pinky": 1.5,
}
_GRID_DEG = np.arange(0.0, 106.0, 0.5)  # joint search grid, finer than the sensor can tell


@dataclass(frozen=True)
class Wearer:
    """One person wearing the glove: their hand, how the glove sits, how they grasp.

    ``hand_length_mm`` wrist crease to middle fingertip; ``spacing_mm`` between finger
    centre lines; ``thickness_mm`` finger half depth (palm side to bone axis);
    ``r_flat_ohm`` and ``sensitivity`` per strip (see the module text); ``mcp_cover`` and
    ``dip_cover`` the fraction of the knuckle and fingertip joint bend each strip spans;
    ``squeeze_deg`` how far past contact they press; ``curl`` the fraction of each joint's
    range a finger that touches nothing closes to; ``placement`` where they hold an object:
    its centre this many radii behind the knuckle line; ``gap_mm`` mean palm-to-object gap.
    """

    id: str
    hand_length_mm: float
    spacing_mm: float
    thickness_mm: float
    r_flat_ohm: tuple[float, ...]
    sensitivity: tuple[float, ...]
    mcp_cover: tuple[float, ...]
    dip_cover: tuple[float, ...]
    squeeze_deg: float
    curl: float
    placement: float
    gap_mm: float
    vcc_v: float = 5.0
    r_fixed_ohm: float = 47_000.0
    adc_bits: int = 10
    noise_v: float = 0.008

    @classmethod
    def random(cls, rng: np.random.Generator, wearer_id: str) -> Wearer:
        """A plausible adult wearer (hand length 165-200 mm) with a glove put on by hand."""
        length = float(np.clip(rng.normal(182.0, 10.0), 160.0, 205.0))
        scale = length / 182.0
        n = len(FINGERS)
        return cls(
            id=wearer_id,
            hand_length_mm=length,
            spacing_mm=19.0 * scale * float(rng.uniform(0.93, 1.07)),
            thickness_mm=8.0 * scale * float(rng.uniform(0.9, 1.1)),
            r_flat_ohm=tuple(float(v) for v in 25_000.0 * rng.uniform(0.7, 1.3, n)),
            sensitivity=tuple(float(v) for v in rng.uniform(0.8, 1.2, n)),
            mcp_cover=tuple(float(v) for v in rng.uniform(0.75, 0.95, n)),
            dip_cover=tuple(float(v) for v in rng.uniform(0.6, 0.9, n)),
            squeeze_deg=float(rng.uniform(2.0, 8.0)),
            curl=float(rng.uniform(0.6, 0.9)),
            placement=float(rng.uniform(0.3, 0.8)),
            gap_mm=float(rng.uniform(0.0, 3.0)),
        )

    # -- geometry ------------------------------------------------------------------------
    def segments_mm(self, finger: str) -> tuple[float, ...]:
        return tuple(r * self.hand_length_mm for r in _SEGMENT_RATIOS[finger])

    def lateral_mm(self, finger: str) -> float:
        return _LATERAL_SPACINGS[finger] * self.spacing_mm

    # -- sensing -------------------------------------------------------------------------
    def sensed_bend_deg(self, finger: str, joints_deg: np.ndarray) -> float:
        """The bend one strip spans: part of the knuckle, the middle joint, part of the tip."""
        i = FINGERS.index(finger)
        if len(joints_deg) == 2:  # thumb: MCP partly, IP fully
            return float(self.mcp_cover[i] * joints_deg[0] + joints_deg[1])
        return float(
            self.mcp_cover[i] * joints_deg[0] + joints_deg[1] + self.dip_cover[i] * joints_deg[2]
        )

    def volts(self, bends_deg: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Divider voltages (V) for the five strips' bends (deg), with noise and ADC steps."""
        r = np.asarray(self.r_flat_ohm) * (
            1.0 + np.asarray(self.sensitivity) * np.maximum(bends_deg, 0.0) / 90.0
        )
        v = self.vcc_v * r / (r + self.r_fixed_ohm)
        if rng is not None:
            v = v + rng.normal(0.0, self.noise_v, v.shape)
        step = self.vcc_v / (2**self.adc_bits - 1)
        return np.clip(np.round(v / step) * step, 0.0, self.vcc_v)


@dataclass(frozen=True)
class GraspGeometry:
    """The object as the glove's wearer holds it: ``shape`` cylinder or sphere, diameter and
    (cylinder) length in mm. A cylinder lies across the palm, axis along the knuckle line."""

    shape: str
    diameter_mm: float
    length_mm: float


DIP_PER_PIP = 2.0 / 3.0
"""Human fingers cannot bend the tip joint alone: DIP flexion follows PIP at about 2/3
(Rijpkema and Girard 1991), one tendon (the profundus) driving both."""


def _chain_reach(
    segments: tuple[float, ...],
    joints: np.ndarray,
    centre: tuple[float, float],
    first: int = 0,
) -> np.ndarray:
    """Least distance (mm) from ``centre`` to the digit's segments ``first``.. for each row
    of joint angles (deg).

    The digit starts at the origin along +x and flexes toward +z; ``joints`` is (k, n).
    Segments before ``first`` place the rest but are not measured (they already touch).
    """
    cx, cz = centre
    k = joints.shape[0]
    x = np.zeros(k)
    z = np.zeros(k)
    heading = np.zeros(k)
    reach = np.full(k, np.inf)
    for j, seg in enumerate(segments):
        heading = heading + np.radians(joints[:, j])
        ux, uz = np.cos(heading), np.sin(heading)
        if j >= first:
            t = np.clip((cx - x) * ux + (cz - z) * uz, 0.0, seg)
            reach = np.minimum(reach, np.hypot(x + t * ux - cx, z + t * uz - cz))
        x, z = x + seg * ux, z + seg * uz
    return reach


def _curl_digit(
    segments: tuple[float, ...],
    joint_max: tuple[float, ...],
    centre: tuple[float, float],
    radius: float | None,
    free_curl: float,
) -> np.ndarray:
    """Joint angles (deg) of one digit curling onto a circle, proximal joint first.

    The digit starts straight along +x from its base joint at the origin and flexes toward
    +z. ``radius`` None (nothing under this digit) curls every joint to ``free_curl`` of its
    range. Otherwise the base joint turns, the rest straight, until the digit comes within
    ``radius`` of ``centre``; then the distal joints turn together (a finger's DIP at
    :data:`DIP_PER_PIP` of its PIP) until they meet it too, or reach their range.
    """
    n = len(segments)
    limits = np.asarray(joint_max)
    if radius is None:
        return free_curl * limits
    # Stage 1: the base joint alone.
    grid = _GRID_DEG[limits[0] >= _GRID_DEG]
    trial = np.zeros((grid.size, n))
    trial[:, 0] = grid
    touching = np.nonzero(_chain_reach(segments, trial, centre) <= radius)[0]
    base = float(grid[touching[0]]) if touching.size else float(grid[-1])
    # Stage 2: the distal joints, coupled.
    grid = _GRID_DEG[limits[1] >= _GRID_DEG]
    trial = np.zeros((grid.size, n))
    trial[:, 0] = base
    trial[:, 1] = grid
    if n == 3:
        trial[:, 2] = np.minimum(DIP_PER_PIP * grid, limits[2])
    touching = np.nonzero(_chain_reach(segments, trial, centre, first=1) <= radius)[0]
    row = trial[touching[0]] if touching.size else trial[-1]
    return row.astype(float)


def grasp_joints(
    wearer: Wearer,
    obj: GraspGeometry,
    rng: np.random.Generator | None,
    variation: float = 1.0,
) -> dict[str, np.ndarray]:
    """Joint flexion (deg) of every digit holding ``obj``, with this grasp's variation.

    ``variation`` scales the grasp-to-grasp variation (placement across and along the palm,
    palm gap, joint scatter); 0 makes every grasp of one wearer and object the same apart
    from sensor noise (a diagnostic: how much of the classifiers' error that variation
    causes). The random draws are the same for any value, so runs compare grasp for grasp.
    """
    r = obj.diameter_mm / 2.0
    jitter = (
        (lambda s: variation * float(rng.normal(0.0, s))) if rng is not None else (lambda s: 0.0)
    )
    # Where this grasp put the object: across the palm and behind the knuckle line.
    y0 = jitter(0.12 * wearer.spacing_mm)
    back = max(0.0, (wearer.placement + jitter(0.08)) * r)
    gap = max(0.0, wearer.gap_mm + jitter(1.0))
    # The digits' bone axes lie a finger half-depth below the palm surface the object meets.
    lift = r + gap + wearer.thickness_mm
    centre = (-back, lift)
    # A digit is a tube of radius ``thickness_mm`` round its bone axis, and the axis lies in
    # the digit's plane at lateral offset y from the object's centre line. The axis meets
    # the object inflated by the tube radius: for a cylinder lying across the palm (centred
    # on y0) a circle of radius r + t wherever its length reaches the finger's side; for a
    # sphere the slice of the inflated sphere, radius sqrt((r + t)^2 - y^2), so a finger
    # whose centre line passes beside a small ball still meets it with its side.
    t = wearer.thickness_mm
    joints: dict[str, np.ndarray] = {}
    for finger in FINGERS:
        y = wearer.lateral_mm(finger) - y0
        half_width = 0.45 * wearer.spacing_mm
        inflated: float | None
        if obj.shape == "sphere":
            rho_sq = (r + t) ** 2 - y * y
            inflated = math.sqrt(rho_sq) if rho_sq > 0.0 else None
        elif abs(y) - half_width <= obj.length_mm / 2.0:
            inflated = r + t
        else:
            inflated = None
        seg = wearer.segments_mm(finger)
        limits = _JOINT_MAX_DEG[finger]
        # The thumb comes round from the other side of the object, nearer its centre.
        c = (-0.3 * back, lift) if finger == "thumb" else centre
        angles = _curl_digit(seg, limits, c, inflated, wearer.curl)
        if inflated is not None:
            angles = angles + wearer.squeeze_deg
        if rng is not None:
            angles = angles + variation * rng.normal(0.0, 3.0, angles.shape)
        joints[finger] = np.clip(angles, 0.0, np.asarray(limits))
    return joints


def pose_joints(
    wearer: Wearer, pose: str, rng: np.random.Generator | None
) -> dict[str, np.ndarray]:
    """Joint flexion (deg) for the calibration poses: ``open`` (flat, relaxed) or ``closed``
    (a fist)."""
    out = {}
    for finger in FINGERS:
        limits = np.asarray(_JOINT_MAX_DEG[finger])
        if pose == "open":
            angles = np.full(limits.shape, 4.0)
        elif pose == "closed":
            angles = 0.95 * limits
        else:
            raise ValueError(f"unknown pose {pose!r}")
        if rng is not None:
            angles = angles + rng.normal(0.0, 2.5, angles.shape)
        out[finger] = np.clip(angles, 0.0, limits)
    return out


def read_glove(
    wearer: Wearer, joints: dict[str, np.ndarray], rng: np.random.Generator | None
) -> np.ndarray:
    """The five strip voltages (V, thumb to pinky) for a hand posture."""
    bends = np.array([wearer.sensed_bend_deg(f, joints[f]) for f in FINGERS])
    return wearer.volts(bends, rng)


def sample_grasp(
    wearer: Wearer,
    obj: GraspGeometry,
    rng: np.random.Generator | None,
    variation: float = 1.0,
) -> np.ndarray:
    """One glove reading (V, five sensors) of ``wearer`` holding ``obj`` (``variation``: see
    :func:`grasp_joints`)."""
    return read_glove(wearer, grasp_joints(wearer, obj, rng, variation), rng)


def sample_pose(wearer: Wearer, pose: str, rng: np.random.Generator | None) -> np.ndarray:
    """One glove reading (V) of a calibration pose ("open" or "closed")."""
    return read_glove(wearer, pose_joints(wearer, pose, rng), rng)
