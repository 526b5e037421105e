# The skill model: a TP-HSMM with branches learned by EM (gtn_torch.skills.tp_hsmm.TPHSMM.fit).
# hydra.utils.instantiate(cfg) gives fit(demos, spec, manifold=None, **these settings) as a partial.
_target_: gtn_torch.skills.tp_hsmm.TPHSMM.fit
_partial_: true
reg: 1.0e-5            # variance added to every covariance diagonal (tangent units^2)
max_iter: 50           # EM cap (a RuntimeWarning when reached)
tol: 1.0e-6            # stop when the objective changes by less than this many nats per step
karcher_iter: 1        # Karcher steps per M-step
init_karcher_iter: 3   # Karcher steps in the initial M-step
duration_std_min: 1.0  # duration std floor (steps)
duration_std_rel: 0.1  # duration std floor (fraction of the mean)
shrinkage: 0.5         # few-demo covariance shrinkage lambda in [0, 1]
