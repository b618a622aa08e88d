# Controller gains, shared by every module unless `module_types` below (per module type) or an
# arm configuration (per module, modules[i].controller) overrides them.
# Units: s-channel quantities are link-side rad/s and rad/s^2; torques are motor-side N m.
# Every value follows a rule stated in docs/parameters.md, section 5 "Controller gains"; the
# same rules hold for A, B and C3 (none is tuned on one configuration).
insmc:
  k1: 60.0            # 1/s, first-block proportional gain (eq. 17)
  k2: 5.0             # 1/s, z2 integrator gain (eq. 22); k1 - k2 = 55 1/s is the error bandwidth
  sigma1: 2.0         # rad/s, must exceed max |d y_r/dt| (0.55 rad/s over A, B, C3)
  # lag on s2 = 0: |dy_r| sqrt((sigma2/sigma1)^2 + (w/(sigma1 eps1))^2)/(k1 - k2)  (D14)
  epsilon1: 100.0     # 1/rad: h sigma1 eps1 = 0.2, the Euler s1 filter within 12 % of its ODE
  sigma2: 0.01        # rad/s: = w/eps1 at the task frequency w = 1 rad/s (both lag terms equal)
  k3: 5.0             # rad/s^2, reaching gain (eq. 29)
  epsilon_s: 0.05     # rad/s, boundary layer of sat (eq. 30); k3/epsilon_s = 100 1/s
  uncertainty_bound_nm: 0.02     # rho_f: bound on the non-parametric friction error (eq. 28)
  rho_n: [0.004, 0.005, 0.003, 0.0]  # bounds on the variable parameter errors (eq. 27)
  epsilon_boundary: 0.05         # epsilon^i of u0^1 (rad/s)
  epsilon_pn: [0.05, 0.05, 0.05, 0.05]
  # Gamma (eq. 28; "k3" there in the print): (k3/epsilon_s)^2 / (10 b), per module type below;
  # f_tau enters non-linearly and is not adapted
  adaptation_gain: [1.0e-3, 1.0e-3, 1.0e-3, 0.0]
  initialization: converging     # z2(0) = -k2 e1(0) (D13); "paper": z(0) = -e(0), eq. (8), (10)
  vgsta:              # eq. (33), (36): Gonzalez, Moreno & Fridman 2012; constant bounds (D10)
    rho_v: 1.0
    epsilon2: 1.0
    zeta1: 1.0
    zeta2: 1.0
    phi: 1.0
    kappa3: 1.0
smc:
  lambda: 55.0        # 1/s, s = de/dt + lambda e; = k1 - k2, the same error bandwidth as INSMC
  gain_nm: 0.05       # replaced per module type below
# the baselines (docs/parameters.md, "Baseline laws"): rules from the nominal model, not tuned
pid:                  # motor-side PID, u = f_hat + tau_hat/gamma + (1/b)(d2y_r - kd de - kp e - ki int e)
  kp: 9075.0          # 1/s^2, 3 w^2 with w = k1 - k2 = 55 1/s: the error poles (s + w)^3
  ki: 166375.0        # 1/s^3, w^3
  kd: 165.0           # 1/s, 3 w
adrc:                 # linear ADRC (Gao 2003): ESO of bandwidth omega_o, PD of bandwidth omega_c
  omega_c: 55.0       # rad/s, = k1 - k2, the error bandwidth of SMC and INSMC
  omega_o: 220.0      # rad/s, 4 omega_c (Gao: 3-5 omega_c); h omega_o = 0.22
  b_scale: 1.0        # b0 = the nominal b = 1/(I_m gamma)
module_types:
  # b = 1/(I_m gamma) with the nominal I_m: 76.92 (shoulder), 181.8 (elbow) 1/(kg m^2)
  hd25_shoulder:
    insmc:
      adaptation_gain: [13.0, 13.0, 13.0, 0.0]   # 100^2 / (10 x 76.92)
    smc:
      # sliding threshold (docs/parameters.md): the smallest K of the grid 0.01 x 2^(i/4) N m at
      # which |s| stays within b K h (RMS) on joint1 of A, B and C3
      gain_nm: 0.06727   # 0.01 x 2^(11/4)
  hd17_elbow:
    insmc:
      adaptation_gain: [5.5, 5.5, 5.5, 0.0]      # 100^2 / (10 x 181.8)
    smc:
      # the same rule over joint2 of A and B and joints 2 and 3 of C3 (C3's joint3 sets it)
      gain_nm: 0.04757   # 0.01 x 2^(9/4)
