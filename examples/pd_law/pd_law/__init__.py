"""A motor-side PD law, the example of docs/controllers.md."""

from reconfig_insmc.core.law import DecentralizedLaw, Param, check_finite


class PDController(DecentralizedLaw):
    """
    u = (1/b) (d2y_r - kd de - kp e), e = theta_m/gamma - y_r, clipped to the torque limit.

    b = 1/(I_m gamma) is the nominal input gain (eq. 4); kp, kd in link-side units.
    """

    PARAMETERS = (
        Param("kp", "1/s^2", 3025.0, "proportional gain (omega^2, omega = 55 1/s)", low=0.0),
        Param("kd", "1/s", 110.0, "derivative gain (2 omega)", low=0.0),
    )
    TERM_NAMES = ("e", "de", "u_raw")

    def __init__(self, nominal, gains, period):
        super().__init__(nominal, gains, period)
        self.kp, self.kd = float(gains["kp"]), float(gains["kd"])

    def reset(self, meas, ref, t, held_torque=None):
        super().reset(meas, ref, t, held_torque)  # a PD law keeps no state of its own

    def step(self, meas, ref, t):
        check_finite(meas, ref, t)
        gamma = self.nominal.gear_ratio
        e = meas.theta_m / gamma - ref.position
        de = meas.dtheta_m / gamma - ref.velocity
        u_raw = (ref.acceleration - self.kd * de - self.kp * e) / self.nominal.b
        self._term_values = (e, de, u_raw)
        return self.limit(u_raw, t)
