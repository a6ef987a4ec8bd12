# Best AFLNN variant found by bench/reproduce.py (docs/reproduction.md): the paper's algorithm and
# learning settings (eta 0.3, alpha 0.6, eq. 44, pre-training, 10 ms) with one change, the
# hand-found PID gains the network is pre-trained to: (Kp, Ki, Kd) = (0, 1, 0.5) instead of
# Sect. 5's (1, 1, 0.1), re-found for this plant. Keys not listed keep controller.yaml's defaults.
# Node: --params-file this file (after controller.yaml). Runner: --set pretrain.gains=[0,1,0.5]
/**:
  ros__parameters:
    controller:
      pretrain:
        gains: [0.0, 1.0, 0.5]                 # Kp, Ki, Kd; paper Sect. 5: [1.0, 1.0, 0.1]
