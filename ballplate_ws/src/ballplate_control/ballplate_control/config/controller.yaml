# Defaults of one axis controller (AFL + NN-PID), = AxisConfig() = the paper's set-up.
# Every value is explained in docs/controller.md. Load with --params-file; in Python,
# AxisConfig.from_yaml(path). The design model (plant.*) comes from ballplate_common's plant
# files, not from here.
/**:
  ros__parameters:
    controller:
      afl:                              # Sect. 3.1 / Sect. 5
        poles: [-7.0, -7.0, -7.0, -7.0]        # error-dynamics poles -> [K1..K4] = [2401, 1372, 294, 28]
        poles_imag: [0.0, 0.0, 0.0, 0.0]
        beta_min_fraction: 0.1                 # |beta| >= 0.1 x beta at rest, sign kept
      limits:
        tau_max: 2.0                           # N m plate torque, |tau_AFL + tau_NN| clamp
      nn:                               # Sect. 3.2 / Sect. 6
        eta: 0.3                               # learning rate (Sect. 6)
        momentum: 0.6                          # momentum rate (Sect. 6)
        momentum_rule: classic                 # classic: usual momentum | paper: eqs. 35-38 as printed
        hidden: 5                              # 3-5-3 network (Fig. 4)
        init_scale: 0.5                        # initial weights U(-0.5, 0.5), seeded
        activation_delay: 1.0                  # s after the first update (Sect. 6)
        input_scale: [1.0, 1.0, 1.0]           # network sees [e, int e, e'] / input_scale
        gain_min: [0.0, 0.0, 0.0]              # clamp of [Kp, Ki, Kd]
        gain_max: [20.0, 20.0, 5.0]
        integral_limit: 0.2                    # m s, |int e dt| clamp (anti-windup)
        integral_leak: 0.0                     # 1/s
        integrator_start: activation           # activation | start
        learn_every: 1                         # learning step every n-th update
      jacobian:                         # eq. 44, in law coordinates
        mode: eq44                             # eq44 | constant
        constant_sign: 1.0
        zero_dtau: keep                        # keep | zero | constant
        dtau_eps: 1.0e-9                       # N m
        initial_sign: 1.0
        tau_lag: 0                             # 0: tau(n)-tau(n-1) as printed; 1: tau(n-1)-tau(n-2)
        delta_tau: total                       # total (eq. 33, as printed) | nn (tau_NN alone)
      pretrain:                         # end of Sect. 3.2, gains of Sect. 5
        enabled: true
        gains: [1.0, 1.0, 0.1]
        input_range: [0.15, 0.1, 1.0]          # +- box of e (m), int e (m s), e' (m/s)
        samples: 256
        epochs: 1500
        learning_rate: 0.5
        tolerance: 1.0e-3
      divergence:
        enabled: true
        max_weight_norm: 100.0
        tau_nn_max: 1.0                        # N m
        error_limit: 0.3                       # m
