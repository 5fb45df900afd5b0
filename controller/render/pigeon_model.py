"""The procedural rock pigeon (*Columba livia*): anatomy, colours and bone layout.

The bird is built once, at start-up, as one mesh whose vertices each belong
to one bone (rigid skinning). Per frame only the bone matrices change
(:mod:`controller.render.skeleton`).

Segment frames (docs/ARCHITECTURE.md): x forward, y left, z up, mm.

- **body** origin: the centre of the torso. The body segment frame of the
  data is itself pitched nose-up (``PigeonDimensions.body_frame_pitch_deg``,
  -25° as in the synthetic pigeon); the renderer undoes that constant pitch
  and builds the torso, neck base and hips in the level "anatomy" frame, with
  the torso tipped nose-up by ``body_pitch_deg`` as a standing pigeon's is.
- **head** origin: the centre of the skull; x points along the beak.
- **foot** origin: the point where the toes meet, on the sole (z = 0 of the
  foot frame is the ground for a planted foot); x points along the middle toe.

Bones, in order: body, head, ``NECK_RINGS`` neck rings, then for the left and
the right leg: tibiotarsus (hip → heel), tarsometatarsus (heel → toes), foot.
Sizes are a real rock pigeon's (length 29–37 cm, tail ~11 cm, tarsus ~3 cm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.render.mesh import (
    GLOSSY, IRIDESCENT, MATTE, SKIN, Ellipsoid, Mesh, drop_hidden, drop_unused_vertices, ellipsoid,
    merge, orient_outwards, pattern_rings, ring_chain, rot_x, rot_y, rot_z, solid, tube,
)

NECK_RINGS = 9
BODY_BONE, HEAD_BONE, NECK_FIRST_BONE = 0, 1, 2
LEG_FIRST_BONE = NECK_FIRST_BONE + NECK_RINGS      # left tibia, left tarsus, left foot, right ...
BONE_COUNT = LEG_FIRST_BONE + 6
WING_RADII_MM = (86.0, 13.0, 31.0)
WING_SHAPE_STEP = 4                                 # wing rings: every 4th of 64, plus the pattern's
WING_AROUND = 24                                    # wing sectors (32: ~0.4 ms more per 720p frame)
SMALL_PART_GRID = {"n_lat": 8, "n_lon": 12}     # cere, foot pads: a few mm across
FACE_GRID = {"n_lat": 10, "n_lon": 16}


@dataclass(frozen=True)
class PigeonDimensions:
    """Anatomical attachment points and sizes (mm, degrees), in segment frames."""

    body_frame_pitch_deg: float = -25.0              # pitch of the body segment frame itself in a
                                                     # standing bird (nose-up; as model_export.synth)
    body_pitch_deg: float = -18.0                    # torso nose-up tilt in the level anatomy frame
    neck_base_mm: tuple = (52.0, 0.0, 24.0)          # body frame: where the neck leaves the torso
    neck_base_dir: tuple = (0.55, 0.0, 1.0)          # body frame: neck direction at the base
    neck_end_mm: tuple = (-6.0, 0.0, -9.0)           # head frame: where the neck enters the skull
    neck_end_dir: tuple = (0.45, 0.0, 1.0)           # head frame: neck direction at the skull
    neck_radii_mm: tuple = (30.0, 27.0, 23.0, 19.5, 17.0, 15.0, 13.5, 12.5, 12.0)
    hip_mm: tuple = (6.0, 19.0, -26.0)               # body frame, left hip (right: y mirrored)
    ankle_mm: tuple = (-3.0, 0.0, 5.0)               # foot frame: lower end of the tarsus
    tibia_mm: float = 46.0                           # hip -> heel (intertarsal joint)
    tarsus_mm: float = 32.0                          # heel -> toes


@dataclass(frozen=True)
class PigeonColours:
    """Linear RGB in [0, 1] of each plumage and skin region (rock pigeon)."""

    body: tuple = (0.50, 0.54, 0.62)        # blue-grey
    wing: tuple = (0.60, 0.64, 0.71)        # paler grey wing coverts
    wing_bar: tuple = (0.10, 0.10, 0.13)    # the two black wing bars
    primaries: tuple = (0.22, 0.23, 0.28)   # dark wing tips
    rump: tuple = (0.72, 0.74, 0.78)        # pale rump
    tail_band: tuple = (0.12, 0.12, 0.15)   # dark terminal tail band
    head: tuple = (0.33, 0.36, 0.45)        # darker head
    neck_green: tuple = (0.16, 0.50, 0.32)  # iridescent neck patch: green ...
    neck_purple: tuple = (0.46, 0.22, 0.52)  # ... and purple
    neck_sheen: tuple = (0.30, 0.62, 0.45)  # colour the patch shifts to at grazing angles
    iris: tuple = (0.95, 0.42, 0.08)        # red-orange eye
    pupil: tuple = (0.02, 0.02, 0.02)
    beak: tuple = (0.16, 0.14, 0.14)        # dark beak
    cere: tuple = (0.93, 0.91, 0.87)        # pale cere
    leg: tuple = (0.86, 0.33, 0.36)         # pink-red feet
    claw: tuple = (0.15, 0.13, 0.13)


def _wing_colour(c: PigeonColours, centre, rotation: np.ndarray):
    """Wing pattern in the wing's own frame: two dark bars across the coverts, dark primaries.

    The bars follow the ellipsoid's rings (constant wing-local x), so they are
    clean stripes at any tessellation.
    """
    def paint(p, n):
        local = (p - np.asarray(centre, float)) @ rotation      # undo rotate-then-move
        u = local[:, 0]
        rgb = np.tile(np.asarray(c.wing, float), (len(p), 1))
        for lo, hi in ((10.0, 19.0), (-10.0, -1.0)):
            rgb[(u > lo) & (u < hi) & (local[:, 2] > -20.0)] = c.wing_bar
        rgb[local[:, 0] < -42.0] = c.primaries
        return rgb
    return paint


def _tail_colour(c: PigeonColours):
    def paint(p, n):
        rgb = np.tile(np.asarray(c.body, float), (len(p), 1))
        rgb[p[:, 0] > -85.0] = c.rump
        rgb[p[:, 0] < -150.0] = c.tail_band
        return rgb
    return paint


def _eye_colour(c: PigeonColours, side: float):
    def paint(p, n):
        rgb = np.tile(np.asarray(c.iris, float), (len(p), 1))
        outward = n[:, 1] * side
        rgb[outward > 0.86] = c.pupil
        rgb[outward < 0.25] = c.head
        return rgb
    return paint


def _neck_colour(c: PigeonColours):
    """Neck rings: the iridescent patch on the middle rings, head grey near the skull."""
    def paint(p, n):
        ring = p[:, 0]
        rgb = np.tile(np.asarray(c.neck_green, float), (len(p), 1))
        rgb[ring <= 3] = c.neck_purple      # purple low on the neck, green above
        rgb[ring <= 0] = c.body
        rgb[ring >= NECK_RINGS - 2] = c.head
        return rgb
    return paint


def _part(centre, radii_mm, colour, **kwargs) -> tuple[Mesh, Ellipsoid]:
    """An ellipsoid mesh and the solid it stands for (for :func:`drop_hidden`)."""
    mesh = ellipsoid(centre, radii_mm, colour, **kwargs)
    return mesh, Ellipsoid(tuple(centre), tuple(radii_mm), kwargs.get("rotation"))


def _torso(d: PigeonDimensions, c: PigeonColours) -> list[tuple[Mesh, Ellipsoid]]:
    """Body, breast, tail and wings (body bone) with their solids."""
    tilt = rot_y(d.body_pitch_deg)
    parts = [
        _part((0, 0, 0), (80, 43, 46), solid(c.body), bone=BODY_BONE, rotation=tilt),
        _part((30, 0, 4), (46, 37, 42), solid(c.body), bone=BODY_BONE, rotation=tilt),
        _part((-112, 0, -8), (76, 28, 6), _tail_colour(c), bone=BODY_BONE, rotation=rot_y(-8.0)),
    ]
    for side in (1.0, -1.0):
        wing_rot = rot_z(side * 6.0) @ rot_y(-8.0) @ rot_x(side * -12.0)
        centre = (-38.0, side * 32.0, 6.0)
        paint = _wing_colour(c, centre, wing_rot)
        rings = pattern_rings(centre, WING_RADII_MM, paint, rotation=wing_rot,
                              n_lat=64, n_lon=WING_AROUND, shape_step=WING_SHAPE_STEP)
        parts.append(_part(centre, WING_RADII_MM, paint, bone=BODY_BONE, rotation=wing_rot,
                           n_lon=WING_AROUND, theta=rings))
    return parts


def _head(c: PigeonColours) -> list[tuple[Mesh, Ellipsoid | None]]:
    """Skull, face, beak, cere and eyes (head bone) with their solids (the beak has none)."""
    b = HEAD_BONE
    parts = [
        _part((0, 0, 0), (21, 14.5, 16), solid(c.head), bone=b),
        _part((13, 0, -2), (11, 9, 9), solid(c.head), bone=b, **FACE_GRID),
        (tube(17.0, (3.6, 2.9, 2.0, 0.8), solid(c.beak), bone=b, start=(19, 0, -2.5),
              rotation=rot_y(10.0), material=GLOSSY, flatten=0.75), None),
        _part((19.5, 0, 1.2), (5.5, 4.0, 3.0), solid(c.cere), bone=b, rotation=rot_y(12.0),
              **SMALL_PART_GRID),
    ]
    for side in (1.0, -1.0):
        parts.append(_part((7, side * 11.8, 4.5), (4.2, 3.6, 4.2), _eye_colour(c, side),
                           bone=b, material=GLOSSY, n_lat=10, n_lon=16))
    return parts


def _toe_colour(c: PigeonColours, length_mm: float):
    def paint(p, n):
        rgb = np.tile(np.asarray(c.leg, float), (len(p), 1))
        rgb[np.linalg.norm(p[:, :2], axis=1) > length_mm - 5.0] = c.claw
        return rgb
    return paint


def _leg(d: PigeonDimensions, c: PigeonColours, first_bone: int) -> list[Mesh]:
    tibia = tube(d.tibia_mm, (11.0, 10.0, 7.0, 4.2, 3.4), solid(c.body), bone=first_bone)
    tarsus = tube(d.tarsus_mm, (3.4, 3.1, 2.9, 2.9), solid(c.leg), bone=first_bone + 1,
                  material=SKIN)
    foot = first_bone + 2
    parts = [tibia, tarsus, ellipsoid((0, 0, 3), (5, 4.5, 3.5), solid(c.leg), bone=foot,
                                       material=SKIN, **SMALL_PART_GRID)]
    for angle, length in ((-28.0, 33.0), (0.0, 40.0), (28.0, 33.0), (180.0, 22.0)):
        parts.append(tube(length, (2.6, 2.3, 1.8, 0.9), _toe_colour(c, length), bone=foot,
                          start=(0, 0, 2.2), rotation=rot_z(angle) @ rot_y(3.0),
                          material=SKIN, n_around=8))
    return parts


def build_pigeon_mesh(dims: PigeonDimensions | None = None,
                      colours: PigeonColours | None = None,
                      drop_hidden_triangles: bool = True) -> Mesh:
    """Build the whole bird as one rigidly skinned mesh (``BONE_COUNT`` bones).

    ``drop_hidden_triangles`` leaves out the torso's and the head's triangles
    that lie inside another of their parts (:func:`~controller.render.mesh.
    drop_hidden`; same picture, about a fifth fewer triangles).
    """
    d = dims or PigeonDimensions()
    c = colours or PigeonColours()
    torso, head = _torso(d, c), _head(c)
    if drop_hidden_triangles:
        parts = drop_hidden(torso) + drop_hidden(head)
    else:
        parts = [mesh for mesh, _ in torso + head]
    neck = ring_chain(d.neck_radii_mm, _neck_colour(c), first_bone=NECK_FIRST_BONE,
                      material=IRIDESCENT)
    ring = neck.bone - NECK_FIRST_BONE
    neck.material[(ring <= 0) | (ring >= NECK_RINGS - 2)] = MATTE  # only the patch shimmers
    parts.append(neck)
    parts += _leg(d, c, LEG_FIRST_BONE) + _leg(d, c, LEG_FIRST_BONE + 3)
    return drop_unused_vertices(orient_outwards(merge(parts)))
