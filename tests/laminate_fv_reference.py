"""An independent reference for conduction in laminates of turned plies: a plain vertex-centred
finite-volume solver in 3-D, written from PHYSICS.md §3 (eq. 1 without reactions, K a full
tensor per ply) and nothing of msph's operator.

The body is a box [0, Lx] x [0, Ly] x [0, depth] of plies stacked along z, front (z = 0) first;
ply p has the tensor K_p = R(phi_p) diag(k1, k2, k3) R(phi_p)^T (R: a turn by phi about z, so
K_xz = K_yz = 0), density and heat capacity constant. The nodes are those of msph's lattice
(x_i = i dx, ...), each with its control volume (half cells on the faces); interfaces lie on
node planes, so the control volume of a node on an interface is half in each ply:

* the flux between two nodes along z crosses one ply: -K_zz (T_k+1 - T_k) / dz over the
  control volume's face;
* a lateral face (between nodes i and i + 1 of one plane) is split at the node plane: each half
  has its own ply's K, -(K_xx dT/dx + K_xy dT/dy), dT/dx = (T_i+1 - T_i) / dx, dT/dy the mean
  of the central differences at the two nodes (mirror images beyond the box: adiabatic faces
  far from the heat);
* the front face takes a I(x, y) at each node times its share of the face area.

Explicit Euler at 0.4 of the largest stable step of the 7-point part (the cross terms are
small beside it for the test's plies), second order in space.
"""

from __future__ import annotations

import numpy as np


def ply_tensor(k, angle_deg):
    """(K_xx, K_yy, K_xy, K_zz) of a ply with principal k = (k1, k2, k3) turned by angle_deg."""
    t = np.radians(angle_deg)
    c, s = np.cos(t), np.sin(t)
    k1, k2, k3 = k
    return c * c * k1 + s * s * k2, s * s * k1 + c * c * k2, c * s * (k1 - k2), k3


def solve(counts, spacing, plies, rho_cp, T0, t_end, flux=None, safety=0.4):
    """T (nx, ny, nz) at t_end from T0 (a number, or (nx, ny, nz) at the nodes). ``plies``:
    [(planes thick, (k1, k2, k3), angle_deg), ...] front to back; ``flux(x, y)``: W/m^2 into
    the front face (x, y: node coordinates, 2-D arrays; None: adiabatic)."""
    nx, ny, nz = counts
    dx = dy = dz = float(spacing)
    assert sum(p[0] for p in plies) == nz - 1
    seg = []  # the ply of each segment k -> k + 1 along z
    for cells, k, ang in plies:
        seg += [ply_tensor(k, ang)] * cells
    seg = np.array(seg)  # (nz - 1, 4)
    # per node plane: the lateral tensor of its face halves (front half: segment k - 1, back: k)
    half = np.zeros((nz, 4))
    hz = np.zeros(nz)  # z extent of the plane's control volume
    for k in range(nz):
        if k > 0:
            half[k] += 0.5 * dz * seg[k - 1]
            hz[k] += 0.5 * dz
        if k < nz - 1:
            half[k] += 0.5 * dz * seg[k]
            hz[k] += 0.5 * dz
    # per node plane: sum over face halves of K * extent (W/K per m of face width)
    Kxx_h, Kyy_h, Kxy_h = half[:, 0], half[:, 1], half[:, 2]
    wx = np.full(nx, dx)
    wx[[0, -1]] *= 0.5
    wy = np.full(ny, dy)
    wy[[0, -1]] *= 0.5
    V = wx[:, None, None] * wy[None, :, None] * hz[None, None, :]
    x = np.arange(nx) * dx
    y = np.arange(ny) * dy
    X, Y = np.meshgrid(x, y, indexing="ij")
    q_front = 0.0 if flux is None else flux(X, Y) * wx[:, None] * wy[None, :]  # W into the front nodes
    kmax = max(seg[:, 0].max(), seg[:, 1].max()) + np.abs(seg[:, 2]).max()
    rate = 4.0 * (2 * kmax / dx**2 + seg[:, 3].max() / dz**2) / rho_cp
    steps = int(np.ceil(t_end / (safety * 2.0 / rate)))
    dt = t_end / steps
    T = np.array(np.broadcast_to(np.asarray(T0, dtype=np.float64), (nx, ny, nz)))

    def dy_central(T):  # dT/dy at the nodes, mirror images beyond the faces
        P = np.concatenate([T[:, 1:2], T, T[:, -2:-1]], axis=1)
        return (P[:, 2:] - P[:, :-2]) / (2 * dy)

    def dx_central(T):
        P = np.concatenate([T[1:2], T, T[-2:-1]], axis=0)
        return (P[2:] - P[:-2]) / (2 * dx)

    for _ in range(steps):
        Q = np.zeros_like(T)
        # x faces: between i and i + 1, width wy, height: the plane's halves (in Kxx_h)
        gx = (T[1:] - T[:-1]) / dx
        gy = 0.5 * (dy_central(T)[1:] + dy_central(T)[:-1])
        F = -(Kxx_h[None, None, :] * gx + Kxy_h[None, None, :] * gy) * wy[None, :, None]
        Q[:-1] -= F
        Q[1:] += F
        # y faces
        gy = (T[:, 1:] - T[:, :-1]) / dy
        gx = 0.5 * (dx_central(T)[:, 1:] + dx_central(T)[:, :-1])
        F = -(Kyy_h[None, None, :] * gy + Kxy_h[None, None, :] * gx) * wx[:, None, None]
        Q[:, :-1] -= F
        Q[:, 1:] += F
        # z faces: one ply each
        F = -seg[None, None, :, 3] * (T[:, :, 1:] - T[:, :, :-1]) / dz * (wx[:, None, None] * wy[None, :, None])
        Q[:, :, :-1] -= F
        Q[:, :, 1:] += F
        Q[:, :, 0] += q_front
        T = T + dt * Q / (rho_cp * V)
    return T
