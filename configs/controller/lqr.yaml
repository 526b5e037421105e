# Double-integrator LQR tracker of the retrieved Gaussian sequence (gtn_torch.control.LqrTracker).
# hydra.utils.instantiate(cfg.controller) builds the module.
_target_: gtn_torch.control.LqrTracker
dt: 0.01          # control step [s] (the skill model's dt_s)
r: 1.0e-5         # acceleration weight (R = r I), as retrieval's control_cost
vel_weight: 0.0   # weight on velocity in Q (the model carries no velocity targets by default)
backend: auto     # auto | autograd | torch | numpy
