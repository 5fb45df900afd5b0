"""Frame content: what the bird does in display slot k, independent of timing.

:class:`ContentEngine` owns the modes (data, not flags: a mode is a
:class:`controller.records.Mode`), the body integrator, the arena and
the display interpolation. Its output for slot ``k`` depends only on the
bundle, the seed, ``k`` and the mode changes (with the slot they apply at),
so :mod:`controller.replay` can regenerate a session from its log.

Modes (each switch re-seeds the model history from the last ``N`` frames
shown, so the hand-over is continuous):

- ``generate``: ``RuntimeModel.step_generate``; ``reset(seed, history)`` at the
  switch (``history=None`` at session start: the bundle's seed history).
- ``playback``: the trial's frames in order, looping; dims the trial lacks are
  filled in by ``RuntimeModel.step_fillin`` (called every frame, so the model
  history follows the played frames).
- ``hold``: the last frame with zero ground-plane motion and heading change.
- ``blank``: as ``hold`` but not drawn (background only).
- ``closedloop``: as ``generate``, with the body steered by a behaviour
  (:mod:`controller.behaviours`) relative to the live bird: before each slot
  the engine reads the tracking input (``track``: the newest sample, or the
  logged one in replay) into the slot's tracking record; while the state is
  ``TRACKING`` the behaviour's turn and speed act on the integrator's copy of
  each frame (and a freeze holds the posture without consuming a model frame);
  otherwise the plain gait goes on (the open-loop fallback). The model frames
  do not depend on the steering, so they may be computed ahead
  (:meth:`ContentEngine.prefetch`, a small queue): the slot itself then costs
  only the integration, and the sample it uses can be read just before it.

Display rate vs model rate: display slot ``k`` shows model time
``q = k * fps_model / fps_display`` (exact integer arithmetic). The model steps
until frame ``ceil(q)`` exists; positions are interpolated linearly between
frames ``floor(q)`` and ``ceil(q)``, rotations by blending the two matrices
and re-orthonormalising (Gram-Schmidt); consecutive model frames differ by a
few degrees, where this equals slerp to well below a pixel. At equal rates
``q = k`` and no interpolation happens.
"""

from __future__ import annotations

import numpy as np

from controller.arena import Arena
from controller.kinematics import BodyIntegrator, StartPose
from controller.records import (TCOL_BEHAVIOUR, TCOL_EYE, TCOL_FREEZE, TCOL_POSE, TCOL_SPEED, TCOL_STATE,
                                TCOL_TURN, TRACK_FLOAT_COLUMNS, TRACK_INT_COLUMNS, Mode, TrackState)
from controller.tracking.poses import heading_of
from controller.schedule import exact_rate
from controller.trial import Trial

_MOTION_COLS = (0, 1, 3)


class ContentEngine:
    """Deterministic per-slot pose source.

    Parameters
    ----------
    model : FrameModel
        The runtime model (``reset``, ``step_generate``, ``step_fillin``).
    order : int
        Model history length N.
    arena : Arena
    model_fps, display_hz : float
    behaviours : tuple of controller.behaviours.Behaviour
        The rig's behaviours, by index (closed-loop mode).
    track : LiveTrack or LoggedTrack, optional
        The tracking input of closed-loop mode (``read(k, track_int, track_float) -> state``).
    prefetch_frames : int
        Model frames :meth:`prefetch` may compute ahead in closed-loop mode.
    camera : controller.tracking.head_camera.HeadCamera, optional
        Head-tracked perspective: each slot's camera (``camera.view``/``proj``) follows the
        tracked eye in closed-loop mode (the calibrated eye otherwise).

    Attributes
    ----------
    track_int : ndarray (len(TRACK_INT_COLUMNS),) int64
    track_float : ndarray (len(TRACK_FLOAT_COLUMNS),) float64
        The current slot's tracking record (state ``NONE`` outside closed-loop mode).
    """

    def __init__(self, model, order: int, arena: Arena, model_fps: float, display_hz: float,
                 behaviours: tuple = (), track=None, prefetch_frames: int = 8, camera=None):
        self.model = model
        self.order = int(order)
        self.arena = arena
        ratio = exact_rate(model_fps) / exact_rate(display_hz)
        self._ratio_num, self._ratio_den = ratio.numerator, ratio.denominator
        self.integrator = BodyIntegrator(StartPose(np.zeros(2), 0.0))
        self.frame = np.zeros(24, dtype=np.float32)  # latest model frame (the one logged)
        self._integ_frame = np.zeros(24)
        self._history = np.zeros((self.order, 24), dtype=np.float32)  # ring, row = step % N
        self._prev_pos, self._cur_pos = np.zeros((4, 3)), np.zeros((4, 3))
        self._prev_rot, self._cur_rot = np.tile(np.eye(3), (4, 1, 1)), np.tile(np.eye(3), (4, 1, 1))
        self.out_pos_mm = np.zeros((4, 3), dtype=np.float32)
        self.out_rot = np.zeros((4, 3, 3), dtype=np.float32)
        self._blend = np.zeros((4, 3, 3))
        self._col = np.zeros(4)
        self._tmp43 = np.zeros((4, 3))
        self.steps = 0  # model frames computed so far
        self.mode = Mode.BLANK
        self._trial: Trial | None = None
        self._trial_pos = 0
        self._prepare = getattr(model, "prepare_generate", None)
        self.behaviours, self.track, self.camera = tuple(behaviours), track, camera
        self.behaviour = None
        self.track_int = np.zeros(len(TRACK_INT_COLUMNS), np.int64)
        self.track_float = np.zeros(len(TRACK_FLOAT_COLUMNS))
        self._queue = np.zeros((max(1, int(prefetch_frames)), 24), dtype=np.float32)  # ring of model frames
        self._q_head = self._q_len = 0
        self._tracking = False
        self._live = (0.0, 0.0, 0.0)  # live bird x, y (mm), heading (rad) of this slot

    # -- modes -------------------------------------------------------------
    def set_mode(self, mode: str, seed: int = 0, trial: Trial | None = None,
                 behaviour: str | int | None = None) -> None:
        """Switch mode from the next model step on (re-seeds the model history).

        ``behaviour`` (closed loop): a behaviour's index or name (None: the first).
        """
        code = Mode.parse(mode)
        history = self.history() if self.steps >= self.order else None
        self._q_len = 0  # frames computed ahead continue the old model state: never shown now
        if code is Mode.CLOSEDLOOP:
            self.behaviour = self._behaviour(behaviour)
            self.behaviour.reset()
        if code in (Mode.GENERATE, Mode.CLOSEDLOOP):
            self.model.reset(int(seed), history)
        elif code is Mode.PLAYBACK:
            if trial is None:
                raise ValueError("playback needs a trial")
            self._trial, self._trial_pos = trial, 0
            self.model.reset(int(seed), history)
        self.mode = code

    def _behaviour(self, which):
        if not self.behaviours or self.track is None:
            raise ValueError("closed-loop mode needs behaviours and a tracking input")
        if which is None:
            return self.behaviours[0]
        if isinstance(which, str):
            return next(b for b in self.behaviours if b.name == which)
        return self.behaviours[int(which)]

    def history(self) -> np.ndarray:
        """(N, 24) float32 of the last N frames, lag 1 first."""
        idx = (self.steps - 1 - np.arange(self.order)) % self.order
        return self._history[idx].copy()

    # -- per slot ----------------------------------------------------------
    def model_time(self, k: int) -> tuple[int, int]:
        """(floor, remainder numerator) of model time q for display slot k; q = m + rem / den."""
        num = k * self._ratio_num
        return num // self._ratio_den, num % self._ratio_den

    def advance_to_slot(self, k: int) -> int:
        """Step the model as needed and write the display pose of slot k.

        Returns the index of the latest model frame (``self.frame``).
        """
        m, rem = self.model_time(k)
        need = m + (1 if rem else 0)
        if self.mode == Mode.CLOSEDLOOP:
            self._read_track(k)
        else:
            self.track_int[TCOL_STATE] = TrackState.NONE
        if self.camera is not None:
            self.camera.update(self._tracking and self.mode == Mode.CLOSEDLOOP, self.track_float[TCOL_POSE],
                               self.track_float[TCOL_EYE])
        while self.steps <= need:
            self._step()
        if rem == 0 or self.steps - 1 == m:
            np.copyto(self.out_pos_mm, self._cur_pos)
            np.copyto(self.out_rot, self._cur_rot)
        else:
            self._interpolate(rem / self._ratio_den)
        return self.steps - 1

    def prepare(self, k: int) -> None:
        """Compute slot k's model frame ahead of time (generate mode), off the critical path.

        Uses ``RuntimeModel.prepare_generate`` where the model has it; the
        content is identical to computing it at the deadline.
        """
        if self.mode != Mode.GENERATE or self._prepare is None:
            return
        m, rem = self.model_time(k)
        if self.steps <= m + (1 if rem else 0):
            self._prepare()

    @property
    def queued(self) -> int:
        """Model frames computed ahead and not yet shown (closed loop)."""
        return self._q_len

    def prefetch(self) -> bool:
        """Closed loop: compute one model frame ahead into the queue (False: full, or another mode)."""
        if self.mode != Mode.CLOSEDLOOP or self._q_len >= len(self._queue):
            return False
        self.model.step_generate(self._queue[(self._q_head + self._q_len) % len(self._queue)])
        self._q_len += 1
        return True

    def _read_track(self, k: int) -> None:
        """Slot k's tracking record: the sample, its state; the behaviour's output is summed in _step."""
        ti, tf = self.track_int, self.track_float
        self._tracking = self.track.read(k, ti, tf) == TrackState.TRACKING
        ti[TCOL_BEHAVIOUR] = self.behaviour.index
        tf[TCOL_TURN], tf[TCOL_SPEED], tf[TCOL_FREEZE] = 0.0, 1.0, 0.0
        if self._tracking:
            self._live = (float(tf[0]), float(tf[1]), heading_of(float(tf[3]), float(tf[4]), float(tf[5]),
                                                                 float(tf[6])))

    def _steer(self) -> tuple[float, float, bool]:
        """The behaviour's (turn, speed, freeze) for the next model frame (plain gait when not tracking)."""
        if not self._tracking:
            return 0.0, 1.0, False
        pos0 = self._cur_pos[0]
        out = self.behaviour.steer(float(pos0[0]), float(pos0[1]), self.integrator.heading_rad, *self._live)
        tf = self.track_float
        tf[TCOL_TURN] += out[0]
        tf[TCOL_SPEED], tf[TCOL_FREEZE] = out[1], float(out[2])
        return out

    def _step(self) -> None:
        closed = self.mode == Mode.CLOSEDLOOP
        turn, speed, freeze = self._steer() if closed else (0.0, 1.0, False)
        self._next_frame(freeze)
        self._history[self.steps % self.order] = self.frame
        np.copyto(self._integ_frame, self.frame)
        pos0 = self._cur_pos[0]
        if closed and not freeze:
            self._integ_frame[0] *= speed
            self._integ_frame[1] *= speed
            self._integ_frame[3] += turn
        self._integ_frame[3] += self.arena.steering_rad(pos0[0], pos0[1], self.integrator.heading_rad)
        self._prev_pos, self._cur_pos = self._cur_pos, self._prev_pos
        self._prev_rot, self._cur_rot = self._cur_rot, self._prev_rot
        self.integrator.step(self._integ_frame, self._cur_pos, self._cur_rot)
        self.arena.enforce_wall(self.integrator, self._cur_pos)
        if self.steps == 0:
            np.copyto(self._prev_pos, self._cur_pos)
            np.copyto(self._prev_rot, self._cur_rot)
        self.steps += 1

    def _next_frame(self, freeze: bool = False) -> None:
        mode, out = self.mode, self.frame
        if mode == Mode.GENERATE or (mode == Mode.CLOSEDLOOP and not freeze):
            if self._q_len:
                np.copyto(out, self._queue[self._q_head])
                self._q_head = (self._q_head + 1) % len(self._queue)
                self._q_len -= 1
            else:
                self.model.step_generate(out)
        elif mode == Mode.PLAYBACK:
            trial = self._trial
            i = self._trial_pos
            self.model.step_fillin(trial.frames[i], trial.known[i], out)
            self._trial_pos = (i + 1) % len(trial.frames)
        else:  # hold / blank / a frozen closed loop: keep the posture, no motion
            for c in _MOTION_COLS:
                out[c] = 0.0

    def _interpolate(self, alpha: float) -> None:
        np.subtract(self._cur_pos, self._prev_pos, out=self.out_pos_mm)
        self.out_pos_mm *= alpha
        self.out_pos_mm += self._prev_pos
        blend = self._blend
        np.subtract(self._cur_rot, self._prev_rot, out=blend)
        blend *= alpha
        blend += self._prev_rot
        _orthonormalise_columns(blend, self._col, self._tmp43)
        np.copyto(self.out_rot, blend)


def _orthonormalise_columns(R: np.ndarray, scratch: np.ndarray, tmp: np.ndarray) -> None:
    """Gram-Schmidt on the columns of each (3, 3) in R (4, 3, 3), in place.

    ``scratch`` (4,) and ``tmp`` (4, 3) are preallocated work buffers.
    """
    x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    col = scratch[:, None]
    np.multiply(x, x, out=tmp)
    np.sqrt(tmp.sum(axis=1, out=scratch), out=scratch)
    x /= col
    np.multiply(x, y, out=tmp)
    tmp.sum(axis=1, out=scratch)
    np.multiply(x, col, out=tmp)
    y -= tmp
    np.multiply(y, y, out=tmp)
    np.sqrt(tmp.sum(axis=1, out=scratch), out=scratch)
    y /= col
    z[:, 0] = x[:, 1] * y[:, 2] - x[:, 2] * y[:, 1]
    z[:, 1] = x[:, 2] * y[:, 0] - x[:, 0] * y[:, 2]
    z[:, 2] = x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]
