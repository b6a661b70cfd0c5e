"""Robots in a pymunk space: circles driven by wheel speeds among static walls.

All robots of a batch share one space but never touch each other (shape filters), and every
robot takes the same substeps, so a batch gives exactly the results of the same robots
simulated one by one. Substeps are short enough that no wall is tunnelled through at the
fastest action; a robot that touches a wall is stopped for the rest of the period (and the
simulation puts it back where the period began).
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pymunk.batch as batch

from sim.config import RobotConfig
from sim.track import Track

WALL_TYPE, ROBOT_TYPE = 1, 2
WALL_CATEGORY, ROBOT_CATEGORY = 0b01, 0b10


def substeps_for(robot: RobotConfig, fastest_v: float, fastest_w: float, duration: float) -> int:
    """Substeps per control period so that no point of the body moves more than max_substep_m."""
    travel = (abs(fastest_v) + abs(fastest_w) * robot.body_radius_m) * duration
    return max(1, math.ceil(travel / robot.max_substep_m))


class PhysicsWorld:
    def __init__(self, track: Track, robot: RobotConfig, num_robots: int, substeps: int):
        self.config = robot
        self.substeps = substeps
        self.space = pymunk.Space()
        self.space.collision_slop = 1e-4
        # No penetration correction: it would leave a bias velocity on the body that the next
        # step spends even after a restart moved the body, so a run could not be resumed from a
        # snapshot of poses alone. A touching robot is stopped and put back anyway.
        self.space.collision_bias = 1.0
        self.space.iterations = 4
        for ring in track.walls:
            for a, b in zip(ring[:-1], ring[1:]):
                wall = pymunk.Segment(self.space.static_body, tuple(a), tuple(b), 0.0)
                wall.collision_type = WALL_TYPE
                wall.filter = pymunk.ShapeFilter(categories=WALL_CATEGORY)
                self.space.add(wall)
        self.bodies: list[pymunk.Body] = []
        self._index: dict[pymunk.Body, int] = {}
        for i in range(num_robots):
            body = pymunk.Body(1.0, pymunk.moment_for_circle(1.0, 0, robot.body_radius_m))
            shape = pymunk.Circle(body, robot.body_radius_m)
            shape.collision_type = ROBOT_TYPE
            shape.filter = pymunk.ShapeFilter(categories=ROBOT_CATEGORY, mask=WALL_CATEGORY)
            self.space.add(body, shape)
            self.bodies.append(body)
            self._index[body] = i
        self.touching = np.zeros(num_robots, bool)
        self.space.on_collision(ROBOT_TYPE, WALL_TYPE, begin=self._on_contact, pre_solve=self._on_contact)
        # Velocities and poses move between numpy and the space in bulk (pymunk.batch), in the
        # space's own body order, mapped once to robot indices.
        self._read = batch.Buffer()
        batch.get_space_bodies(self.space, batch.BodyFields.BODY_ID, self._read)
        native = list(np.frombuffer(self._read.int_buf(), dtype=np.uintp))  # may include the static body
        order = np.array([native.index(body.id) for body in self.bodies])
        contiguous = np.array_equal(order, np.arange(order[0], order[0] + num_robots))
        self._order = slice(order[0], order[0] + num_robots) if contiguous else order
        self._native_count = len(native)
        self._velocities = np.zeros((len(native), 3))  # vx, vy, w in native order; the write buffer's storage
        self._write = batch.Buffer()
        self._write.set_float_buf(self._velocities.reshape(-1))
        self._velocity_fields = batch.BodyFields.VELOCITY | batch.BodyFields.ANGULAR_VELOCITY
        self._bulk = num_robots > 4

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        for shape in arbiter.shapes:
            index = self._index.get(shape.body)
            if index is not None:
                self.touching[index] = True

    def place(self, i: int, x: float, y: float, heading: float) -> None:
        body = self.bodies[i]
        body.position = (x, y)
        body.angle = heading
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(body)

    def drive(self, v: np.ndarray, w: np.ndarray, duration: float) -> np.ndarray:
        """Drive each robot ``i`` at linear ``v[k, i]`` and angular ``w[k, i]`` during substep ``k``
        of ``duration``; which robots touched a wall (they stop there)."""
        dt = duration / self.substeps
        collided = np.zeros(len(self.bodies), bool)
        # Off the walls, the heading at substep k is the start heading plus the turns of the
        # substeps before it, so every substep's velocity is known up front.
        heading = self._angles() + dt * (np.cumsum(w, axis=0) - w)
        velocities = np.empty((self.substeps, len(self.bodies), 3))
        np.multiply(v, np.cos(heading), out=velocities[..., 0])
        np.multiply(v, np.sin(heading), out=velocities[..., 1])
        velocities[..., 2] = w
        for k in range(self.substeps):
            self._set_velocities(velocities[k])
            self.touching[:] = False
            self.space.step(dt)
            if self.touching.any():
                collided |= self.touching
                velocities[k + 1 :, collided] = 0.0
        self._set_velocities(np.zeros((len(self.bodies), 3)))
        return collided

    # Bulk transfers (pymunk.batch) pay off from a few robots up; below, body by body is
    # quicker. Both move the same float64 values, so results do not depend on the choice.
    def _angles(self) -> np.ndarray:
        if self._bulk:
            return self._get(batch.BodyFields.ANGLE)[:, 0]
        return np.array([body.angle for body in self.bodies])

    def _set_velocities(self, velocities: np.ndarray) -> None:
        if self._bulk:
            self._velocities[self._order] = velocities
            batch.set_space_bodies(self.space, self._velocity_fields, self._write)
            return
        for body, (vx, vy, w) in zip(self.bodies, velocities.tolist()):
            body.velocity = (vx, vy)
            body.angular_velocity = w

    def _get(self, fields: batch.BodyFields) -> np.ndarray:
        """(N, k) float64 of ``fields`` per robot, in robot order."""
        self._read.clear()
        batch.get_space_bodies(self.space, fields, self._read)
        records = np.frombuffer(self._read.float_buf(), dtype=np.float64).reshape(self._native_count, -1)
        return records[self._order]

    def poses(self) -> np.ndarray:
        """(N, 3): x, y, heading."""
        if self._bulk:
            return self._get(batch.BodyFields.ANGLE | batch.BodyFields.POSITION)[:, [1, 2, 0]]
        return np.array([(*body.position, body.angle) for body in self.bodies])
