"""The PyBullet-simulated hand: handctl's embedded default backend.

What is simulated, and why it is honest enough to measure on:

* **Tendon fingers.** A finger's joints carry no motor. Its servo horn winds a tendon that is a
  stiff spring over the joint pulleys: tension ``T = k * max(0, r_m*th_m - sum r_j*th_j)`` (a
  slack tendon pulls nothing), joint torque ``r_j*T - (k_s*th_j + preload)`` against the return
  springs, and the horn feels ``r_m*T``. Joint torques are applied every physics step, so a
  phalanx blocked by the object leaves the tension to wrap the joints beyond it, and a finger
  that meets nothing closes to its limit drawing only its spring load.
* **Direct joints** (H2's thumb) follow their horn through a force-limited position motor whose
  force cap is the servo's stall torque.
* **Servos, current sensors, pads**: :mod:`handctl.hardware.sim.servo` (speed limit, stall,
  deadband, 50 Hz frames, inrush; ACS712 noise, 10-bit ADC) and QTC pads that fire only on firm
  near-normal contact on their patch.
* **Objects** hang on a "string" (a point constraint at their top whose anchor follows them
  sideways, so it supports weight but not lateral pushes) until :meth:`release_object`.

Determinism: the sensor noise comes from one ``numpy`` generator seeded per backend, and
Bullet is deterministic for the same calls; trials restore a saved state instead of reloading.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handctl.errors import HandctlError, ProfileError
from handctl.hardware.base import HandBackend, HandReading, MotorReading
from handctl.hardware.sim._pybullet import pb
from handctl.hardware.sim.servo import CurrentSensors, ServoBank
from handctl.hardware.sim.snapshot import Framing, SnapshotScale, parse_framing, png_text
from handctl.hardware.sim.urdf import build_urdf, link_name, urdf_path
from handctl.objects import ObjectSpec, read_obj
from handctl.outfiles import atomic_write
from handctl.profile import HandProfile

HAND_FRICTION = 1.0
"""Lateral friction of the hand's links. Bullet multiplies the two bodies' coefficients, so
an object's own friction is the effective coefficient against the hand."""

OVERLAP_TOLERANCE_M = 0.001
"""How far an object may start inside the open hand (m) before placing it is refused:
Bullet would push the two apart violently and the grasp would mean nothing."""

HAND_SPINNING_FRICTION = 0.003
"""Torsional friction of the hand's contacts (m: torque per newton of normal force). Box
phalanges touch in points, which resist no twist; a printed phalanx with its skin or pad
touches over a patch of a few millimetres, and mu * 2/3 * radius (0.8 * 2/3 * 5 mm) is the
twist such a patch resists. Without it a tall object tips out of any three-finger grasp."""

HAND_ROLLING_FRICTION = 0.0005
"""Rolling resistance of the hand's contacts (m: moment per newton about the contact's
tangent axes), for the millimetre-wide patch a pressed phalanx edge makes; point contacts
resist none. Kept small: 2 mm made grasps worse, not better (it let the thumb lever objects
out), so this is a nudge toward soft contact, not a tuned grip."""


@dataclass(frozen=True)
class _Placed:
    spec: ObjectSpec
    height_m: float
    mass_kg: float
    friction: float
    offset_m: tuple[float, float, float]


class SimHand(HandBackend):
    """A hand profile simulated in PyBullet (DIRECT by default; ``gui=True`` opens a window)."""

    name = "sim"

    def __init__(
        self,
        profile: HandProfile,
        *,
        seed: int = 0,
        gui: bool = False,
        zero_drift_v: float = 0.0,
    ) -> None:
        super().__init__(profile)
        self.seed = seed
        self.gui = gui
        self.zero_drift_v = zero_drift_v
        self.client = -1
        self._t = 0.0
        self.physics_steps = 0
        """Physics steps taken since the simulator started (for benchmarks)."""
        self._object: int | None = None
        self._placed: _Placed | None = None
        self._string: int | None = None
        self._object_state: int | None = None
        self._released_pos: np.ndarray | None = None
        self._grip_local = np.zeros(3)
        self._urdf_file: str | None = None
        self._reach: np.ndarray | None = None  # see _hand_reach
        self._shapes: dict[tuple[object, ...], tuple[int, int, float]] = {}
        """(collision shape, visual shape, half depth (m)) per object geometry: see
        :meth:`_object_shapes`. PyBullet's shape ids are the client's, so this goes with it."""

    # ------------------------------------------------------------------ set-up
    def _open(self) -> None:
        if self.gui and sys.platform.startswith("linux"):
            if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                # PyBullet's GUI would print its thread start-up and exit the whole process.
                raise HandctlError(
                    "--gui needs a display, and DISPLAY is not set; run without --gui "
                    "(the simulator runs offscreen) or under xvfb-run"
                )
        self.client = pb.connect(pb.GUI if self.gui else pb.DIRECT)
        if self.client < 0:
            raise HandctlError(
                "cannot start the PyBullet simulator (is a display available for --gui?)"
            )
        try:
            self._build_world()
        except BaseException:
            # open() raised, so close() would find nothing opened: a refused motor map left
            # its simulator connected and its URDF in the temporary folder (a batch worker
            # kept them for the rest of its run).
            self._close()
            raise

    def _build_world(self) -> None:
        """Load the hand into the connected client and save its rest state."""
        p = self.profile
        c = self.client
        self.dt = 1.0 / p.control.physics_hz
        self.substeps = max(1, round(p.control.physics_hz / p.control.rate_hz))
        pb.setTimeStep(self.dt, physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            numSolverIterations=p.control.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        # The URDF goes through a file of ours even for an external hand, so a relative mesh
        # path in it is resolved against the original's folder (PyBullet's search path).
        # The hand's name is free text ('/', spaces, any length): only a safe, short part of it
        # goes into the file name.
        tag = re.sub(r"[^A-Za-z0-9_.-]+", "_", p.name)[:40]
        fd, self._urdf_file = tempfile.mkstemp(prefix=f"handctl-{tag}-", suffix=".urdf")
        with os.fdopen(fd, "w") as fh:
            fh.write(build_urdf(p, export=False))
        if p.urdf is not None:
            pb.setAdditionalSearchPath(str(urdf_path(p).parent), physicsClientId=c)
        hand = pb.loadURDF(
            self._urdf_file,
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=c,
        )
        if hand < 0:
            raise HandctlError(f"hand {p.name}: PyBullet could not load its URDF")
        self.hand = hand
        self._index_joints()
        self._build_drive_arrays()
        self.servos = ServoBank(p)
        self._rng = np.random.default_rng(self.seed)
        self.sensors = CurrentSensors(p, self._rng, self.zero_drift_v)
        self._rest_state = pb.saveState(physicsClientId=c)

    def _index_joints(self) -> None:
        c = self.client
        self.joint_index: dict[str, int] = {}
        self.link_joint: dict[int, str] = {}
        for i in range(pb.getNumJoints(self.hand, physicsClientId=c)):
            info = pb.getJointInfo(self.hand, i, physicsClientId=c)
            jname = info[1].decode()
            self.joint_index[jname] = i
            self.link_joint[i] = jname
        driven = {j for m in self.profile.motors for j in m.joints}
        missing = sorted(driven - set(self.joint_index))
        if missing:
            where = self.profile.urdf.path if self.profile.urdf else "the generated URDF"
            raise ProfileError(
                f"hand {self.profile.name}: motors drive joints {missing} that {where} does not "
                f"have; its joints: {', '.join(self.joint_index)}"
            )
        links = {lk.joint: lk for f in self.profile.fingers for lk in f.links}
        for jname, i in self.joint_index.items():
            lk = links.get(jname)
            extra = {} if lk is None else {"jointDamping": lk.damping_nms_per_rad}
            pb.changeDynamics(
                self.hand,
                i,
                lateralFriction=HAND_FRICTION,
                spinningFriction=HAND_SPINNING_FRICTION,
                rollingFriction=HAND_ROLLING_FRICTION,
                linearDamping=0.0,
                angularDamping=0.0,
                physicsClientId=c,
                **extra,
            )
            if jname in driven:
                # Free the joint from Bullet's default velocity motor; we drive it ourselves.
                pb.setJointMotorControl2(
                    self.hand, i, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=c
                )
            lower, upper = pb.getJointInfo(self.hand, i, physicsClientId=c)[8:10]
            rest = 0.0 if lower <= 0.0 <= upper or upper < lower else lower
            pb.resetJointState(self.hand, i, rest, physicsClientId=c)
        pb.changeDynamics(
            self.hand,
            -1,
            lateralFriction=HAND_FRICTION,
            spinningFriction=HAND_SPINNING_FRICTION,
            rollingFriction=HAND_ROLLING_FRICTION,
            physicsClientId=c,
        )
        # Which motor each link belongs to (for contacts and pads).
        self.link_motor: dict[int, int] = {}
        finger_motors: dict[str, list[int]] = {}
        for mi, m in enumerate(self.profile.motors):
            finger_motors.setdefault(m.finger, []).append(mi)
            for j in m.joints:
                self.link_motor[self.joint_index[j]] = mi
        # A link no motor drives belongs to the nearest driven joint above it in the tree
        # (a fixed fingertip pad of an external URDF; none in H1/H2).
        parents = {
            i: pb.getJointInfo(self.hand, i, physicsClientId=c)[16]
            for i in self.joint_index.values()
        }
        for li in parents:
            up = li
            while up >= 0 and up not in self.link_motor:
                up = parents[up]
            if up >= 0 and li not in self.link_motor:
                self.link_motor[li] = self.link_motor[up]
        # A motor's contact is its finger's: the source's undergrasp is an active finger that
        # touches nothing, so every motor of a finger (H2's four thumb motors) shares it.
        motors = self.profile.motors
        self.link_owners: dict[int, frozenset[int]] = {
            li: frozenset(finger_motors[motors[mi].finger]) for li, mi in self.link_motor.items()
        }
        self._links = links
        self.pads: list[tuple[int, int, float, float]] = []
        """(motor index, link index, pad centre x (m), half size x (m)) for every pad."""
        for f in self.profile.fingers:
            for lk in f.links:
                li = self.joint_index[lk.joint]
                if li not in self.link_motor:
                    continue
                for k in range(lk.pads):
                    spread = (k + 0.5) / lk.pads - 0.5  # -0.5..0.5 across the pads
                    cx = lk.length_mm / 1000 * (lk.pad_at + spread * min(lk.pad_at, 1 - lk.pad_at))
                    self.pads.append(
                        (self.link_motor[li], li, cx, self.profile.pads.size_mm[0] / 2000)
                    )

    def _build_drive_arrays(self) -> None:
        motors = self.profile.motors
        self.n = len(motors)
        self.tendon_motor = [i for i, m in enumerate(motors) if m.tendon is not None]
        self.direct_motor = [i for i, m in enumerate(motors) if m.direct is not None]
        tj, tm, r, ks, pre = [], [], [], [], []
        rm, k, cdamp = np.zeros(self.n), np.zeros(self.n), np.zeros(self.n)
        for i in self.tendon_motor:
            td = motors[i].tendon
            assert td is not None
            rm[i], k[i], cdamp[i] = td.horn_mm / 1000, td.stiffness_n_per_m, td.damping_ns_per_m
            for j, rj, ksj, prej in zip(
                td.joints, td.pulleys_mm, td.spring_nm_per_rad, td.preload_nm, strict=True
            ):
                tj.append(self.joint_index[j])
                tm.append(i)
                r.append(rj / 1000)
                ks.append(ksj)
                pre.append(prej)
        self.t_joints = tj
        self.t_motor = np.array(tm, dtype=int)
        self.t_r = np.array(r)
        self.t_ks = np.array(ks)
        self.t_pre = np.array(pre)
        self.r_m, self.k_t, self.c_t = rm, k, cdamp
        dj, dm, ratio, zero, gain, force = [], [], [], [], [], []
        for i in self.direct_motor:
            dd = motors[i].direct
            assert dd is not None
            stall = self.profile.servos[motors[i].servo].stall_torque_nm * motors[i].servos
            # The horn carries sum(ratio_j * tau_j) (N*m). Each coupled joint's motor had the
            # whole stall torque (over its ratio), so a servo driving n joints pushed with up
            # to n times its stall; each now gets an equal share, so together they never
            # exceed it (a lone blocked joint of a pair gets half: an honest lower bound
            # rather than a grip the servo cannot make). One joint: stall / |ratio|, as before.
            share = stall / len(dd.joints)
            for j, ra in zip(dd.joints, dd.ratios, strict=True):
                dj.append(self.joint_index[j])
                dm.append(i)
                ratio.append(ra)
                zero.append(dd.zero_deg)
                gain.append(dd.kp)
                force.append(share / max(abs(ra), 1e-6))
        self.d_joints = dj
        self.d_motor = np.array(dm, dtype=int)
        self.d_ratio = np.array(ratio)
        self.d_zero = np.array(zero)
        # Bullet's position gain is the fraction of the error removed per step: above 1 the
        # motor overshoots every step, so a profile's larger kp (H2's T1: 2.0) acts as 1.
        self.d_gain = [min(g, 1.0) for g in gain]
        self.d_force = force
        self.all_joints = self.t_joints + self.d_joints
        self._nt = len(self.t_joints)
        # Routing matrices: tendon path per motor = route @ joint angles (pulley radii, m);
        # horn load of direct motors = gear @ joint motor torques (their ratios).
        self._route = np.zeros((self.n, self._nt))
        self._route[self.t_motor, np.arange(self._nt)] = self.t_r
        self._route_t = self._route.T.copy()
        self._gear = np.zeros((self.n, len(self.d_joints)))
        self._gear[self.d_motor, np.arange(len(self.d_joints))] = self.d_ratio
        self._zero_load = np.zeros(self.n)
        self._load = np.zeros(self.n)
        self._d_sent = np.full(len(self.d_joints), np.nan)

    def _close(self) -> None:
        self._shapes.clear()
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1
        if self._urdf_file:
            Path(self._urdf_file).unlink(missing_ok=True)
            self._urdf_file = None

    def _reset(self) -> None:
        c = self.client
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        if self._string is not None:
            pb.removeConstraint(self._string, physicsClientId=c)
            self._string = None
        if self._object is not None:
            pb.removeBody(self._object, physicsClientId=c)
            self._object = None
            self._placed = None
        pb.restoreState(self._rest_state, physicsClientId=c)
        self.servos.reset()
        self._rng = np.random.default_rng(self.seed)
        self.sensors.rng = self._rng
        self._load = np.zeros(self.n)
        self._d_sent = np.full(len(self.d_joints), np.nan)
        self.last_tendon_torques: list[float] = [0.0] * self._nt
        self._t = 0.0
        self._released_pos = None

    # ------------------------------------------------------------------ objects
    def load_object(
        self,
        spec: ObjectSpec,
        height_m: float,
        *,
        mass_kg: float | None = None,
        friction: float | None = None,
        offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Hang ``spec`` in the hand with its lowest point ``height_m`` below the index.

        The object's axis stands at the profile's ``scene.object_x_mm`` and just clears the
        palm; ``offset_m`` shifts it (robustness trials). ``mass_kg=0`` makes a fixed
        obstacle with no string (test fixtures). Call after :meth:`reset`.
        """
        c = self.client
        sc = self.profile.scene
        mass = sc.mass_kg(mass_kg, spec.mass_kg)  # the one rule session and batch use too
        mu = friction if friction is not None else (spec.friction or sc.default_friction)
        placed = _Placed(spec, height_m, mass, mu, offset_m)
        if self._string is not None:
            # Before the body: removing the body deletes its string with it, and removing
            # the string afterwards made PyBullet print "removeConstraint failed".
            pb.removeConstraint(self._string, physicsClientId=c)
            self._string = None
        if self._object is not None:
            pb.removeBody(self._object, physicsClientId=c)
            self._object = None
        half_l = spec.length_m / 2
        col, vis, half_depth = self._object_shapes(spec)
        x = sc.object_x_mm / 1000 + offset_m[0]
        y = sc.palm_gap_mm / 1000 + half_depth + offset_m[1]
        z = -height_m + half_l + offset_m[2]
        self._object = pb.createMultiBody(mass, col, vis, basePosition=[x, y, z], physicsClientId=c)
        overlap = pb.getClosestPoints(self.hand, self._object, 0.0, physicsClientId=c)
        deepest = min((cp[8] for cp in overlap), default=0.0)
        if deepest < -OVERLAP_TOLERANCE_M:
            pb.removeBody(self._object, physicsClientId=c)
            self._object = None
            raise HandctlError(
                f"object {spec.id} would start {-deepest * 1000:.0f} mm inside the open hand "
                f"{self.profile.name}; it is too large for this hand to be placed in it"
            )
        pb.changeDynamics(
            self._object,
            -1,
            lateralFriction=mu,
            rollingFriction=1e-4,
            spinningFriction=1e-3,
            linearDamping=0.5,
            angularDamping=0.5,
            physicsClientId=c,
        )
        # The string: a point constraint at the top of the object. Its anchor follows the
        # object sideways every control period, so it bears the weight but no lateral push.
        top = [x, y, z + half_l]
        if self._string is not None:
            pb.removeConstraint(self._string, physicsClientId=c)
            self._string = None
        if mass > 0:
            self._string = pb.createConstraint(
                self._object,
                -1,
                -1,
                -1,
                pb.JOINT_POINT2POINT,
                [0, 0, 0],
                [0, 0, half_l],
                top,
                physicsClientId=c,
            )
        self._string_z = top[2]
        self._placed = placed
        self._released_pos = None

    def _object_shapes(self, spec: ObjectSpec) -> tuple[int, int, float]:
        """The collision and visual shapes of ``spec`` and how far it reaches from its centre
        toward the palm (m), built once per geometry and client.

        PyBullet frees no shape with its body (removeCollisionShape refuses one a removed
        body used), so building them per placement grew a long-lived hand (the serial
        emulator's, placing every trial's object) by about 0.5 MB per fruit mesh placed.
        Bodies built on one shape collide exactly as bodies built on copies of it do.
        """
        mesh_stamp: tuple[object, ...] = ()
        if spec.shape == "mesh" and spec.mesh_path is not None:
            # A mesh file edited between placements is read again.
            with contextlib.suppress(OSError):
                st = Path(spec.mesh_path).stat()
                mesh_stamp = (st.st_mtime_ns, st.st_size)
        key = (spec.shape, spec.diameter_m, spec.length_m, str(spec.mesh_path), *mesh_stamp)
        if key in self._shapes:
            return self._shapes[key]
        c = self.client
        r = spec.diameter_m / 2
        half_l = spec.length_m / 2
        half_depth = r  # how far the object reaches from its centre toward the palm (m)
        if spec.shape == "cylinder":
            col = pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=r, height=spec.length_m, physicsClientId=c
            )
            vis = pb.createVisualShape(
                pb.GEOM_CYLINDER,
                radius=r,
                length=spec.length_m,
                rgbaColor=[0.25, 0.45, 0.8, 1],
                physicsClientId=c,
            )
        elif spec.shape == "sphere":
            col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=c)
            vis = pb.createVisualShape(
                pb.GEOM_SPHERE, radius=r, rgbaColor=[0.85, 0.35, 0.2, 1], physicsClientId=c
            )
        elif spec.shape == "box":
            he = [r, r, half_l]
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=he, physicsClientId=c)
            vis = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=he, rgbaColor=[0.4, 0.7, 0.35, 1], physicsClientId=c
            )
        elif spec.shape == "mesh":
            if spec.mesh_path is None:
                raise HandctlError(f"object {spec.id}: shape mesh needs a mesh file")
            # Scale the mesh so that its larger horizontal extent is D_o and its height L_o,
            # and centre it on the body origin, so --diameter/--length mean the same for a
            # mesh as for a cylinder (D_o is that extent, objects.resolve_object). Both
            # horizontal axes take one factor: a 75 x 50 mm bar stays a bar, not a 75 x 75
            # block. A moving mesh collides by its convex hull in Bullet (V-HACD finds the
            # catalog fruit convex).
            lo, hi = (np.asarray(v) for v in read_obj(spec.mesh_path).bounds)
            size = np.maximum(hi - lo, 1e-9)
            across = spec.diameter_m / max(size[0], size[1])
            scale = [across, across, spec.length_m / size[2]]
            half_depth = size[1] * across / 2
            shift = (-(lo + hi) / 2 * scale).tolist()
            mesh = {"fileName": str(spec.mesh_path), "meshScale": scale}
            col = pb.createCollisionShape(
                pb.GEOM_MESH, collisionFramePosition=shift, physicsClientId=c, **mesh
            )
            vis = pb.createVisualShape(
                pb.GEOM_MESH,
                visualFramePosition=shift,
                rgbaColor=[0.8, 0.3, 0.25, 1],
                physicsClientId=c,
                **mesh,
            )
        else:  # pragma: no cover - ObjectSpec validates shapes
            raise HandctlError(f"object {spec.id}: unknown shape {spec.shape!r}")
        if col < 0:
            raise HandctlError(f"object {spec.id}: PyBullet could not build its collision shape")
        self._shapes[key] = (col, vis, half_depth)
        return col, vis, half_depth

    @property
    def has_object(self) -> bool:
        return self._object is not None

    def release_object(self) -> None:
        if self._object is None:
            raise HandctlError("no object to release")
        if self._string is not None:
            pb.removeConstraint(self._string, physicsClientId=self.client)
            self._string = None
        # Watch the object where the hand holds it: the point of its axis at the height of its
        # contacts with the hand (a sphere's centre). A tall object that tilts about the grip
        # has not slipped, though its centre moves, and a ball that turns in place has not
        # either; one that slides or falls moves this point.
        contacts = self._object_contacts()
        pos, orn = self._object_pose()
        if contacts:
            weights = np.array([max(cp[9], 1e-6) for cp in contacts])
            points = np.array([cp[6] for cp in contacts])  # on the object (body B)
            grip = (weights[:, None] * points).sum(axis=0) / weights.sum()
        else:
            grip = pos
        rot = np.asarray(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        along = (
            0.0
            if self._placed is None or self._placed.spec.shape == "sphere"
            else (rot.T @ (grip - pos))[2]
        )
        self._grip_local = np.array([0.0, 0.0, along])
        self._released_pos = pos + rot @ self._grip_local

    def _object_pos(self) -> np.ndarray:
        return self._object_pose()[0]

    def _object_pose(self) -> tuple[np.ndarray, tuple[float, ...]]:
        assert self._object is not None
        pos, orn = pb.getBasePositionAndOrientation(self._object, physicsClientId=self.client)
        return np.asarray(pos), orn

    def object_displacement_mm(self) -> float:
        """How far the object slid in the hand since release (mm), at the grip point."""
        if self._object is None:
            raise HandctlError("no object in the hand")
        if self._released_pos is None:
            return 0.0
        pos, orn = self._object_pose()
        rot = np.asarray(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        grip = pos + rot @ self._grip_local
        return float(np.linalg.norm(grip - self._released_pos) * 1000)

    def set_gravity(self, direction: tuple[float, float, float]) -> None:
        d = np.asarray(direction, dtype=float)
        d = d / (np.linalg.norm(d) or 1.0)
        pb.setGravity(*(9.81 * d), physicsClientId=self.client)

    # ------------------------------------------------------------------ control cycle
    def _send(self, commands: Mapping[str, float]) -> None:
        cmd = self.servos.command.copy()
        names = self.servos.names
        for name, value in commands.items():
            cmd[names.index(name)] = value
        self.servos.set_commands(cmd)

    def _physics_step(self, wound: np.ndarray, targets: list[float] | None) -> None:
        """One physics step: tendon torques from the wound tendon lengths ``r_m * theta_m``
        (m), new direct-joint targets (rad) when their horns moved, then stepSimulation."""
        # The hot path: a few small matrix products and at most two PyBullet calls besides
        # stepSimulation; see benchmarks/bench_trial.py.
        c = self.client
        states = pb.getJointStates(self.hand, self.all_joints, physicsClientId=c)
        nt = self._nt
        load = self._zero_load
        if nt:
            tq = np.array([s[0] for s in states[:nt]])
            tqd = np.array([s[1] for s in states[:nt]])
            stretch = wound - self._route @ tq
            tension = np.maximum(self.k_t * stretch - self.c_t * (self._route @ tqd), 0.0)
            tension *= stretch > 0
            tau = self._route_t @ tension - self.t_ks * tq - self.t_pre
            self.last_tendon_torques = tau.tolist()
            pb.setJointMotorControlArray(
                self.hand,
                self.t_joints,
                pb.TORQUE_CONTROL,
                forces=self.last_tendon_torques,
                physicsClientId=c,
            )
            load = self.r_m * tension
        if self.d_joints:
            if targets is not None:
                # Position motor targets persist in Bullet: resend only when a horn moved.
                pb.setJointMotorControlArray(
                    self.hand,
                    self.d_joints,
                    pb.POSITION_CONTROL,
                    targetPositions=targets,
                    forces=self.d_force,
                    positionGains=self.d_gain,
                    physicsClientId=c,
                )
            applied = np.array([s[3] for s in states[nt:]])
            load = load + self._gear @ applied
        self._load = load
        pb.stepSimulation(physicsClientId=c)

    def _step(self) -> HandReading:
        horns = self.servos.advance(self.substeps * self.dt, self._load, self.substeps)
        wound = self.r_m * np.radians(horns)
        if self.d_joints:
            horns_d = horns[:, self.d_motor]
            moved = (horns_d != np.vstack([self._d_sent, horns_d[:-1]])).any(axis=1)
            targets = np.radians(self.d_ratio * (horns_d - self.d_zero)).tolist()
            self._d_sent = horns_d[-1].copy()
        else:
            moved = np.zeros(self.substeps, dtype=bool)
            targets = [None] * self.substeps
        for k in range(self.substeps):
            self._physics_step(wound[k], targets[k] if moved[k] else None)
        self._t += self.substeps * self.dt
        self.physics_steps += self.substeps
        if self._string is not None and self._object is not None:
            pos = self._object_pos()
            pb.changeConstraint(
                self._string,
                [pos[0], pos[1], self._string_z],
                maxForce=1e4,
                physicsClientId=self.client,
            )
        return self._read()

    def _read(self) -> HandReading:
        current = self.servos.current_a(self._load)
        counts = self.sensors.sample_counts(current)
        amps = self.sensors.counts_to_current(counts)
        torque = self.sensors.current_to_torque(amps)
        sensed = dict(
            zip(self.sensors.index, zip(amps.tolist(), torque.tolist(), strict=True), strict=True)
        )
        pads = self._pad_flags()
        motors: dict[str, MotorReading] = {}
        for i, name in enumerate(self.servos.names):
            a, tq = sensed.get(i, (None, None))
            motors[name] = MotorReading(
                command_deg=float(self.servos.command[i]),
                current_a=a,
                torque_nm=tq,
                pads=pads.get(i, ()),
            )
        return HandReading(t_s=self._t, motors=motors)

    # ------------------------------------------------------------------ sensing and truth
    def _object_contacts(self) -> list[tuple]:
        if self._object is None:
            return []
        return pb.getContactPoints(self.hand, self._object, physicsClientId=self.client)

    def _pad_flags(self) -> dict[int, tuple[bool, ...]]:
        if not self.pads:
            return {}
        contacts = self._object_contacts()
        flags: dict[int, list[bool]] = {}
        pm = self.profile.pads
        cos_max = math.cos(math.radians(pm.max_angle_deg))
        by_link: dict[int, list[tuple]] = {}
        for cp in contacts:
            by_link.setdefault(cp[3], []).append(cp)
        for mi, li, cx, half in self.pads:
            fired = False
            for cp in by_link.get(li, ()):
                if cp[9] < pm.force_threshold_n:
                    continue
                ls = pb.getLinkState(
                    self.hand, li, computeForwardKinematics=True, physicsClientId=self.client
                )
                pos, orn = ls[4], ls[5]
                rot = np.asarray(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
                local = rot.T @ (np.asarray(cp[5]) - np.asarray(pos))
                thick = self._links[self.link_joint[li]].thickness_mm / 1000
                # Contact normal points from the object (B) to the hand (A); the pad faces +y.
                normal_local = rot.T @ -np.asarray(cp[7])
                on_face = local[1] > thick / 2 - 2e-3 and abs(local[0] - cx) <= half
                if on_face and normal_local[1] >= cos_max:
                    fired = True
                    break
            flags.setdefault(mi, []).append(fired)
        return {mi: tuple(v) for mi, v in flags.items()}

    CONTACT_FORCE_N = 0.3
    """Total normal force (N) with which the object must press on a finger for the finger to
    count as touching it. A grasping finger at its threshold presses with 1.5-3 N; an object
    pushed by the thumb against the knuckles grazes the proximal phalanges with ~0.1 N, which
    a person judging an undergrasp (as the source did, by eye) would not call contact."""

    def contacts(self) -> Mapping[str, bool] | None:
        force = np.zeros(self.n)
        for cp in self._object_contacts():
            for i in self.link_owners.get(cp[3], ()):
                force[i] += cp[9]
        return {
            name: bool(force[i] >= self.CONTACT_FORCE_N) for i, name in enumerate(self.servos.names)
        }

    def load_torques_nm(self) -> Mapping[str, float] | None:
        return dict(zip(self.servos.names, self._load.tolist(), strict=True))

    def joint_angles_deg(self) -> dict[str, float]:
        """Every joint's angle (deg), for tests and traces."""
        states = pb.getJointStates(
            self.hand, list(self.joint_index.values()), physicsClientId=self.client
        )
        return {j: math.degrees(s[0]) for j, s in zip(self.joint_index, states, strict=True)}

    def horn_deg(self) -> dict[str, float]:
        """True servo horn angles (deg); hobby servos do not report these."""
        return dict(zip(self.servos.names, self.servos.horn.tolist(), strict=True))

    def aim_angle(self, motor: str, z_m: float) -> float:
        """The angle (servo deg) of ``motor`` that puts its finger's tip nearest height ``z_m``.

        Searched in 1 degree steps on the kinematics alone (joints set, nothing stepped), with
        the finger's other directly driven joints half closed, as they are around an object;
        the simulator state is restored afterwards.
        """
        m = self.profile.motor(motor)
        if m.direct is None:
            raise HandctlError(f"motor {motor}: only a directly driven joint can be aimed")
        c = self.client
        finger = next((f for f in self.profile.fingers if f.name == m.finger), None)
        if finger is None:
            raise HandctlError(f"motor {motor}: its finger {m.finger!r} has no geometry to aim")
        tip_link = self.joint_index[finger.links[-1].joint]
        tip_len = finger.links[-1].length_mm / 1000
        saved = pb.saveState(physicsClientId=c)
        best, best_err = m.rest_deg, math.inf
        try:
            for other in self.profile.motors:
                if other.finger == m.finger and other.name != motor and other.direct is not None:
                    half = (other.rest_deg + other.max_deg) / 2
                    for j, ratio in zip(other.direct.joints, other.direct.ratios, strict=True):
                        q = math.radians(ratio * (half - other.direct.zero_deg))
                        pb.resetJointState(self.hand, self.joint_index[j], q, physicsClientId=c)
            for angle in np.arange(m.min_deg, m.max_deg + 1e-9, 1.0):
                for j, ratio in zip(m.direct.joints, m.direct.ratios, strict=True):
                    q = math.radians(ratio * (angle - m.direct.zero_deg))
                    pb.resetJointState(self.hand, self.joint_index[j], q, physicsClientId=c)
                ls = pb.getLinkState(
                    self.hand, tip_link, computeForwardKinematics=True, physicsClientId=c
                )
                rot = np.asarray(pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
                tip = np.asarray(ls[4]) + rot[:, 0] * tip_len
                err = abs(tip[2] - z_m)
                if err < best_err - 1e-9:
                    best, best_err = float(angle), err
        finally:
            pb.restoreState(saved, physicsClientId=c)
            pb.removeState(saved, physicsClientId=c)
        return best

    @property
    def time_s(self) -> float:
        return self._t

    # ------------------------------------------------------------------ pictures
    SNAPSHOT_FOV_DEG = 45.0
    """The snapshot camera's vertical field of view (deg), both framings."""

    def _look(self, target: list[float], distance: float) -> list[float]:
        """The snapshot camera's view matrix (PyBullet's column-major 16 floats) aimed at
        ``target`` (m) from ``distance`` (m): the palm side of the hand, slightly from above
        and from the fingertips. z is up."""
        return list(pb.computeViewMatrixFromYawPitchRoll(
            target, distance, yaw=205, pitch=-22, roll=0, upAxisIndex=2,
            physicsClientId=self.client,
        ))  # fmt: skip

    def _fit(
        self, points: np.ndarray, aspect: float, *, margin: float = 1.1
    ) -> tuple[list[float], float]:
        """The camera's target and distance (m) that put every one of ``points`` (N x 3, m)
        inside the field of view at width/height ``aspect``, with ``margin`` (1.1: 10 %),
        centred.

        In camera coordinates (OpenGL, looking down -z) moving back by d - 1 from distance 1
        adds d - 1 to each point's depth and leaves x and y as they are; the target is then
        moved sideways onto the middle of the points' projection, and the distance fitted
        again (three passes settle it to a pixel)."""
        tan_v = math.tan(math.radians(self.SNAPSHOT_FOV_DEG / 2))
        tan_h = tan_v * aspect
        target = ((points.min(axis=0) + points.max(axis=0)) / 2).tolist()
        homogeneous = np.hstack([points, np.ones((len(points), 1))])
        distance = 1.0
        for _ in range(3):
            m = np.asarray(self._look(target, 1.0)).reshape(4, 4).T  # column-major
            cam = homogeneous @ m.T
            depth = -cam[:, 2]
            reach = np.maximum(np.abs(cam[:, 0]) / tan_h, np.abs(cam[:, 1]) / tan_v)
            distance = max(float((1.0 - depth + margin * reach).max()), 0.05)
            # Where the points land (normalised device coordinates, -1..1) from there.
            at = depth + distance - 1.0
            x, y = cam[:, 0] / (tan_h * at), cam[:, 1] / (tan_v * at)
            cx, cy = (x.min() + x.max()) / 2, (y.min() + y.max()) / 2
            shift = m[0, :3] * cx * tan_h * distance + m[1, :3] * cy * tan_v * distance
            target = (np.asarray(target) + shift).tolist()
        return target, distance

    def _hand_corners(self) -> np.ndarray:
        """The corners (N x 3, m) of every link's axis-aligned box as the hand stands now."""
        c = self.client
        corners = []
        for link in range(-1, pb.getNumJoints(self.hand, physicsClientId=c)):
            lo, hi = pb.getAABB(self.hand, link, physicsClientId=c)
            corners += [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]  # fmt: skip
        return np.asarray(corners)

    def _hand_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand's axis-aligned box (m) as it stands now, every link."""
        corners = self._hand_corners()
        return corners.min(axis=0), corners.max(axis=0)

    def _hand_reach(self) -> np.ndarray:
        """Points (N x 3, m) around everything the hand fills in any pose: its links' box
        corners with every joint at its lower limit, at zero (open, as it starts) and at its
        upper limit (closed). Found on the kinematics alone (nothing stepped); the simulator
        state is restored. Cached: the hand's base is fixed, so they are the profile's."""
        if self._reach is not None:
            return self._reach
        c = self.client
        joints = []
        for j in range(pb.getNumJoints(self.hand, physicsClientId=c)):
            info = pb.getJointInfo(self.hand, j, physicsClientId=c)
            if info[2] == pb.JOINT_REVOLUTE and info[9] > info[8]:
                joints.append((j, float(info[8]), float(info[9])))
        saved = pb.saveState(physicsClientId=c)
        poses = []
        try:
            for pose in ("lower", "zero", "upper"):
                for j, lower, upper in joints:
                    q = {"lower": lower, "upper": upper}.get(pose, min(max(0.0, lower), upper))
                    pb.resetJointState(self.hand, j, q, physicsClientId=c)
                poses.append(self._hand_corners())
        finally:
            pb.restoreState(saved, physicsClientId=c)
            pb.removeState(saved, physicsClientId=c)
        self._reach = np.vstack(poses)
        return self._reach

    FIXED_FRAME_MARGIN_M = 0.025
    """How far above and below the hand's reach (m) the fixed camera shows an object."""

    def fixed_frame_points(self) -> np.ndarray:
        """Points (N x 3, m; the hand frame is the world frame) that the fixed camera keeps in
        view: the hand in any pose (:meth:`_hand_reach`) and where an object it grasps lies,
        a vertical cylinder D_h across (the widest the hand takes, G_r = 1) with its axis at
        ``scene.object_x_mm`` and its side at the palm gap, over the hand's own height and
        :data:`FIXED_FRAME_MARGIN_M` above and below. Framing every object whole (the
        catalog's 9.5 in bottle hung at the profile's lowest height) drew H2 about 90 px
        across a 320 x 240 tile: what is grasped is inside the hand, so a long object is
        cut off at the picture's edge instead, and a dropped one falls out of it."""
        p = self.profile
        r = p.D_h_m / 2
        reach = self._hand_reach()
        z_lo = float(reach[:, 2].min()) - self.FIXED_FRAME_MARGIN_M
        z_hi = float(reach[:, 2].max()) + self.FIXED_FRAME_MARGIN_M
        x, y = p.scene.object_x_mm / 1000, p.scene.palm_gap_mm / 1000 + r
        # 16 points around a circle, pushed out so that the polygon holds the circle.
        angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = r / math.cos(math.pi / 16)
        rim = np.stack([x + ring * np.cos(angles), y + ring * np.sin(angles)], axis=1)
        cylinder = [[px, py, z] for px, py in rim for z in (z_lo, z_hi)]
        return np.vstack([reach, np.asarray(cylinder)])

    def _auto_camera(
        self, width: int, height: int
    ) -> tuple[list[float], float, np.ndarray, np.ndarray]:
        """Target and distance (m) framing what is there now: the hand, and the object as far
        as it lies near the hand, filling 85 % of the picture; and that box (m)."""
        c = self.client
        # A fixed camera cut off a long bottle, a large cup and a dropped object: above and
        # beside the hand that is the longest catalog object (9.5 in); below it, an object
        # that fell further is shown at the edge, falling, rather than the hand shrunk to a
        # speck. z is up.
        lo, hi = self._hand_box()
        if self._object is not None:
            olo, ohi = (np.asarray(v) for v in pb.getAABB(self._object, physicsClientId=c))
            near_lo = lo - np.array([0.25, 0.25, 0.08])  # m
            near_hi = hi + 0.25
            olo = np.clip(olo, near_lo, near_hi)
            ohi = np.clip(ohi, near_lo, near_hi)
            lo, hi = np.minimum(lo, olo), np.maximum(hi, ohi)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])  # fmt: skip
        target, distance = self._fit(corners, width / height)
        tan_v = math.tan(math.radians(self.SNAPSHOT_FOV_DEG / 2))
        tan_h = tan_v * width / height
        m = np.asarray(self._look(target, 1.0)).reshape(4, 4).T
        far = distance + float(np.linalg.norm(hi - lo)) + 0.1

        # The box's corners stick out beyond the bodies in it (an oblique box's silhouette is
        # larger than what it holds), so a small draft render finds where the pixels of the
        # hand and object really are, and the camera is centred on them and moved in until
        # they fill 85 % of the picture.
        dw, dh = 160, max(1, round(160 * height / width))
        for _ in range(2):  # the second pass corrects the perspective of the first's move
            seg = np.asarray(
                pb.getCameraImage(
                    dw,
                    dh,
                    self._look(target, distance),
                    self._projection(width / height, far),
                    renderer=pb.ER_TINY_RENDERER,
                    physicsClientId=c,
                )[4]
            ).reshape(dh, dw)
            rows, cols = np.nonzero(seg >= 0)
            if not rows.size:
                break
            # Normalised device coordinates of the drawn pixels' box: -1..1, y up.
            x0, x1 = (2 * cols.min() / dw - 1), (2 * (cols.max() + 1) / dw - 1)
            y0, y1 = (1 - 2 * (rows.max() + 1) / dh), (1 - 2 * rows.min() / dh)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            right, up = m[0, :3], m[1, :3]
            shift = right * cx * tan_h * distance + up * cy * tan_v * distance
            target = (np.asarray(target) + shift).tolist()
            fill = max((x1 - x0) / 2, (y1 - y0) / 2)
            distance = max(0.05, distance * fill / 0.85)
        return target, distance, lo, hi

    def _projection(self, aspect: float, far: float) -> list[float]:
        return list(pb.computeProjectionMatrixFOV(
            self.SNAPSHOT_FOV_DEG, aspect, 0.01, far, physicsClientId=self.client
        ))  # fmt: skip

    def snapshot(
        self, path: Path, *, width: int = 800, height: int = 600, framing: Framing = "auto"
    ) -> SnapshotScale:
        """Render the hand and object offscreen to a PNG (like the source's photographs).

        ``framing`` ``"auto"`` moves the camera in until this grasp's hand and object fill
        the picture (a small sphere fills it as a tall bottle does); ``"fixed"`` uses one
        camera for the hand profile (:meth:`fixed_frame_points` in view), so every object and
        hand pose of this hand is drawn at one scale. ``width`` and ``height`` are pixels.
        Returns the framing and the scale (mm per pixel at the hand's centre), which the PNG
        also carries as text chunks (:mod:`handctl.hardware.sim.snapshot`).
        """
        # No matplotlib.use("Agg"): imsave writes a PNG through PIL with no backend, and
        # switching it changed the pyplot backend of the script or notebook calling this.
        import matplotlib.image as mpimg

        framing = parse_framing(framing, what="framing")
        if framing == "fixed":
            points = self.fixed_frame_points()
            # A small margin: the points are box corners and a polygon around a circle,
            # already outside what they stand for.
            target, distance = self._fit(points, width / height, margin=1.03)
            lo, hi = points.min(axis=0), points.max(axis=0)
        else:
            target, distance, lo, hi = self._auto_camera(width, height)
        view = self._look(target, distance)
        far = distance + float(np.linalg.norm(hi - lo)) + 0.5  # m; also a dropped object
        _, _, rgba, _, _ = pb.getCameraImage(
            width,
            height,
            view,
            self._projection(width / height, far),
            renderer=pb.ER_TINY_RENDERER,
            lightDirection=[0.4, 1, 1],
            physicsClientId=self.client,
        )
        img = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]
        # The scale at the depth of the centre of the hand's reach (not of its pose now, so
        # that two fixed snapshots of one hand give one number).
        reach = self._hand_reach()
        centre = np.append((reach.min(axis=0) + reach.max(axis=0)) / 2, 1.0)
        depth = -float((np.asarray(view).reshape(4, 4).T @ centre)[2])
        tan_v = math.tan(math.radians(self.SNAPSHOT_FOV_DEG / 2))
        scale = SnapshotScale(framing, 2 * depth * tan_v / height * 1000)
        # A temporary file of its own beside the PNG (an X.tmp.png of the user's would be
        # overwritten and removed), replacing the PNG in one step.
        with atomic_write(path) as tmp:
            mpimg.imsave(tmp, img, format="png", metadata=png_text(scale))
        return scale


__all__ = ["SimHand", "link_name"]
