"""An independent reference for the platform's statics and rest dynamics.

Plain numpy on the parsed ``config/platform.yaml`` (a dict from PyYAML), no
import of ``parallel_platform``: its own closed-form leg inverse kinematics
(crank circle meets rod sphere), body positions, finite-difference Jacobians
with respect to the endplate pose, and the virtual-power balance at zero
velocity,

    S^T tau = sum_b J_b^T m_b (a_b - g) + J_wb^T I_b dw_b/dt + S^T J_r S x_ddot,

with ``a_b = J_b x_ddot`` and ``dw_b/dt = J_wb x_ddot`` (no velocity terms at
rest).  Tests compare the package's virtual-cut dynamics, the PD
controller's gravity torques and the README's figures with it, so that a
wrong number read by the model loader cannot agree with itself.

Assumptions, asserted on the document: rods are axially symmetric with their
centre of mass on the rod axis (then the rod's inertia does not depend on
how the universal joint orients its cross section).
"""

import numpy as np

STEP = 1e-6


def _rotation(rotation_vector):
    angle = np.linalg.norm(rotation_vector)
    if angle < 1e-15:
        return np.eye(3)
    k = rotation_vector / angle
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * skew + (1.0 - np.cos(angle)) * skew @ skew


def _inertia_matrix(moments):
    ixx, iyy, izz, ixy, ixz, iyz = moments
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


class ReferencePlatform:
    """The platform of a parsed YAML document, computed from scratch."""

    def __init__(self, document):
        root = document['platform']
        self.gravity = np.array(root['gravity'], dtype=float)
        self.home = np.array(root['home_position'], dtype=float)
        self.crank_length = float(root['crank']['length'])
        self.rod_length = float(root['rod']['length'])
        self.crank = root['crank']
        self.rod = root['rod']
        rod_com = np.array(self.rod['center_of_mass'], dtype=float)
        rod_inertia = _inertia_matrix(self.rod['inertia'])
        assert rod_com[0] == 0.0 and rod_com[1] == 0.0, 'rod centre of mass off its axis'
        assert rod_inertia[0, 0] == rod_inertia[1, 1] and not np.any(
            rod_inertia[np.triu_indices(3, 1)]), 'rod not axially symmetric'
        self.rotor_inertia = float(root['actuator']['rotor_inertia'])
        self.legs = []
        for leg in root['legs']:
            axis = np.array(leg['axis'], dtype=float)
            axis /= np.linalg.norm(axis)
            zero = np.array(leg['crank_zero_direction'], dtype=float)
            zero /= np.linalg.norm(zero)
            self.legs.append((np.array(leg['pivot'], dtype=float), axis, zero,
                              np.cross(axis, zero), np.array(leg['endplate_joint'], dtype=float)))
        # Endplate and payload as two bodies rigid with the endplate frame.
        self.plate_bodies = [(float(root[name]['mass']),
                              np.array(root[name]['center_of_mass'], dtype=float),
                              _inertia_matrix(root[name]['inertia']))
                             for name in ('endplate', 'payload')]

    # -- kinematics -------------------------------------------------------------------------

    def pose(self, offset):
        """Endplate pose for a 6-vector offset ``[dp, dphi]`` from home (phi: base axes).

        ``offset`` may also be a pair ``(centre, delta)``: the pose ``centre``
        (an offset) moved by ``delta`` on the left, ``exp(dphi) R``, so that
        derivatives in ``delta`` are in base-frame twist coordinates anywhere.
        """
        if isinstance(offset, tuple):
            centre, delta = offset
            return (self.home + centre[:3] + delta[:3],
                    _rotation(delta[3:]) @ _rotation(centre[3:]))
        return self.home + offset[:3], _rotation(offset[3:])

    def crank_angles(self, offset):
        """Closed form: A cos t + B sin t = C, the root nearer zero (cranks near horizontal)."""
        position, rotation = self.pose(offset)
        angles = []
        for pivot, _, zero, quarter, joint in self.legs:
            d = position + rotation @ joint - pivot
            a, b = d @ zero, d @ quarter
            c = (d @ d + self.crank_length ** 2 - self.rod_length ** 2) / (2 * self.crank_length)
            base, spread = np.arctan2(b, a), np.arccos(c / np.hypot(a, b))
            roots = [np.angle(np.exp(1j * (base + sign * spread))) for sign in (1.0, -1.0)]
            angles.append(min(roots, key=abs))
        return np.array(angles)

    def _points(self, offset):
        """Per leg: crank centre of mass, universal joint, rod unit vector; plate pose."""
        position, rotation = self.pose(offset)
        angles = self.crank_angles(offset)
        crank_com = np.array(self.crank['center_of_mass'], dtype=float)
        legs = []
        for angle, (pivot, axis, zero, quarter, joint) in zip(angles, self.legs):
            along = np.cos(angle) * zero + np.sin(angle) * quarter
            frame = np.column_stack([along, np.cross(axis, along), axis])
            universal = pivot + self.crank_length * along
            rod = (position + rotation @ joint - universal) / self.rod_length
            legs.append((pivot + frame @ crank_com, frame, universal, rod))
        return legs, position, rotation

    def actuator_jacobian(self, offset=None):
        """S = d theta / d x by central differences of :meth:`crank_angles`."""
        offset = np.zeros(6) if offset is None else offset
        return np.column_stack([(self.crank_angles((offset, STEP * unit))
                                 - self.crank_angles((offset, -STEP * unit))) / (2 * STEP)
                                for unit in np.eye(6)])

    # -- dynamics at rest -------------------------------------------------------------------

    def _generalised_force(self, offset, acceleration):
        """Q in pose coordinates: sum J^T m (a - g) + J_w^T I dw/dt, at zero velocity."""
        jacobian = self.actuator_jacobian(offset)
        differences = []
        for unit in np.eye(6):
            plus = self._points((offset, STEP * unit))
            minus = self._points((offset, -STEP * unit))
            differences.append((plus, minus))
        legs, _, rotation = self._points(offset)
        force = np.zeros(6)
        rod_com = float(self.rod['center_of_mass'][2])
        rod_inertia = _inertia_matrix(self.rod['inertia'])
        for index, (_, frame, _, rod) in enumerate(legs):
            axis = self.legs[index][1]
            # Crank: centre of mass and angular velocity theta_dot * axis.
            j_crank = np.column_stack([(plus[0][index][0] - minus[0][index][0]) / (2 * STEP)
                                       for plus, minus in differences])
            w_crank = np.outer(axis, jacobian[index])
            inertia = frame @ _inertia_matrix(self.crank['inertia']) @ frame.T
            force += self._body_force(float(self.crank['mass']), j_crank, w_crank, inertia,
                                      acceleration)
            # Rod: centre of mass on the axis; angular velocity alpha a + beta n with
            # n = a x r / |a x r| (universal joint: crank axis, then the cross axis),
            # solved from d r / dt = w x r.
            j_rod = np.column_stack([
                (plus[0][index][2] + rod_com * plus[0][index][3]
                 - minus[0][index][2] - rod_com * minus[0][index][3]) / (2 * STEP)
                for plus, minus in differences])
            j_direction = np.column_stack([(plus[0][index][3] - minus[0][index][3]) / (2 * STEP)
                                           for plus, minus in differences])
            cross = np.cross(axis, rod)
            cross /= np.linalg.norm(cross)
            basis = np.column_stack([np.cross(axis, rod), np.cross(cross, rod)])
            coefficients = np.linalg.lstsq(basis, j_direction, rcond=None)[0]
            w_rod = np.outer(axis, coefficients[0]) + np.outer(cross, coefficients[1])
            inertia = (rod_inertia[0, 0] * (np.eye(3) - np.outer(rod, rod))
                       + rod_inertia[2, 2] * np.outer(rod, rod))
            force += self._body_force(float(self.rod['mass']), j_rod, w_rod, inertia,
                                      acceleration)
        for mass, com, body_inertia in self.plate_bodies:
            # com = p + R c; with R -> exp(dphi) R: d com = dp - (R c) x dphi.
            lever = rotation @ com
            skew = np.array([[0.0, -lever[2], lever[1]], [lever[2], 0.0, -lever[0]],
                             [-lever[1], lever[0], 0.0]])
            j_plate = np.hstack([np.eye(3), -skew])
            w_plate = np.hstack([np.zeros((3, 3)), np.eye(3)])
            force += self._body_force(mass, j_plate, w_plate,
                                      rotation @ body_inertia @ rotation.T, acceleration)
        return force, jacobian

    def _body_force(self, mass, j_linear, j_angular, inertia, acceleration):
        linear = j_linear @ acceleration
        angular = j_angular @ acceleration
        return j_linear.T @ (mass * (linear - self.gravity)) + j_angular.T @ (inertia @ angular)

    def torques_at_rest(self, acceleration, offset=None):
        """Actuator torques for an endplate acceleration at zero velocity [N m].

        Returns ``(total, rotor)``: ``total`` includes the reflected rotor
        inertia's ``J_r S x_ddot``, which is returned on its own as ``rotor``.
        """
        offset = np.zeros(6) if offset is None else np.asarray(offset, dtype=float)
        acceleration = np.asarray(acceleration, dtype=float)
        force, jacobian = self._generalised_force(offset, acceleration)
        rotor = self.rotor_inertia * (jacobian @ acceleration)
        return np.linalg.solve(jacobian.T, force) + rotor, rotor

    def static_torques(self, offset=None):
        """Torques that hold the platform at rest against gravity [N m]."""
        return self.torques_at_rest(np.zeros(6), offset)[0]
