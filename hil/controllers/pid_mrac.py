"""PID+MRAC (paper section 3.1, Figure 8): the MRAC of :mod:`hil.controllers.mrac`
with its outer loop a full PID on the tracking error instead of I-PD:

    u   = K_p e_r + K_I int(e_r) dt + K_d e_r',   e_r = r - x_p              (eq. 43 as u)
    tau = M_hat u + N_hat - F_p e - F_v e'                                    (eq. 46)

The adaptation, the reference model x_m'' = u and the SPR check are unchanged;
for two joints this is the Sadegh-Horowitz style combination of Figure 9 with
M_hat and N_hat adapted as in eq. 55-57. Once adapted, the arm follows
x'' = u, i.e. (s^3 + K_d s^2 + K_p s + K_I) x = (K_d s^2 + K_p s + K_I) r: the
same poles as MRAC's I-PD loop, but with the PID's zeros, so the response is
fast at first and overshoots before coming back, as the paper describes.
"""
from __future__ import annotations

import numpy as np

from hil.controllers.mrac import MRAC
from hil.signals import JointState, Reference


class PIDMRAC(MRAC):
    #: the outer loop here is a PID on e_r = r − x_p (eq. 43 as u)
    outer_loop_docs = {
        "kp": "K_p: the outer PID's gain on e_r = r − x_p, u = K_p e_r + K_I ∫e_r dt + K_d e_r'",
        "ki": "K_I: the outer PID's gain on the integrated tracking error ∫e_r dt",
        "kd": "K_d: the outer PID's gain on the velocity error e_r' = r' − x_v",
    }

    def bumpless_integral(self, x_p: np.ndarray, x_v: np.ndarray) -> np.ndarray:
        return np.zeros(self.n)  # the PID acts on r - x_p, which starts at 0 on a trajectory

    def outer_loop(self, state: JointState, ref: Reference) -> np.ndarray:
        p = self.p
        return p.K_p * (ref.q_d - state.q) + p.K_I * self.z + p.K_d * (ref.qd_d - state.qd)
