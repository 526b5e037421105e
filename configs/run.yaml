# The main job: learn skills from demonstrations, then teach the task network online (Alg. 1) with an
# operator, then a frozen test phase. `python experiments/run.py` runs it on its defaults.
defaults:
  - _self_
  - task: bin_sorting
  - features: relative
  - selector/branch: bayesian    # logistic: the paper's (docs/results/tuning.md says why)
  - selector/edge: bayesian
  - protocol: default
  - skill_model: tp_hsmm  # the skill model's fit (configs/skill_model)
  - operator: simulated
  - backend: mujoco
  - logger: tensorboard
  - method: gtn           # after features/selector: a method may override them
  - experiment: null      # last: an experiment file overrides everything above

seed: 0                   # tuning range: 0-9999; report range: >= 10000 (configs/protocol)
threads: 1                # torch threads: these are small matrices, one thread avoids spin overhead
out_dir: ${hydra:runtime.output_dir}

skills:
  executor: learned        # learned (the paper) | expert (scripted skills: isolates coordination)
  demos_per_branch: 3      # per (skill, branch): 27 (assembly) / 37 (bin sorting) demonstrations (docs/results/tuning.md)
  demo_seed: ${seed}       # each seed records its own demonstrations
  cache_dir: ${oc.env:GTN_CACHE,${hydra:runtime.cwd}/data_cache}
  retrieval: {}

network:
  node_branch: false       # beyond the paper: a node's edge selector also sees which branch its skill just ran

coordinator:
  rho_edge: 0.8
  rho_branch: 0.8
  max_steps: 12
  min_samples: 0
  novelty_threshold: null  # beyond the paper, for selectors that cannot tell (3.0 with logistic selectors)
  confirm_below: null      # beyond the paper: re-ask an answer the data contradict (p below this)
  ask_when_no_progress: true  # beyond the paper: a confident choice that would repeat a try from the same scene asks
  same_scene_m: 0.02       # ... the same scene: every object within this distance (m) and angle (rad) of its pose then
  same_scene_rad: 0.25
  learn_from_success: false  # beyond the paper: a solved learning execution also teaches the choices the robot made itself
  checkpoint_every: 1

bootstrap:                # beyond the paper: before anyone answers, the TMP search solves simulated problems
  problems: 0             # ... this many (0: none, the paper); each solved one teaches its decisions
  seed: 300000            # their instance seeds (+ seed * 1e6): a stream apart from learning, test and OOD
  time_budget_s: 60.0     # per search
  max_depth: 6

loop:
  n_train: 20
  n_test: 20
  train_seed: 0
  test_seed: 100000
  test_mode: autonomous   # autonomous (no operator: the headline) | assisted (operator answers, reported apart)
  n_ood: 0                # out-of-distribution problems after the test (the cell's ood_params), reported as ood_*
  ood_seed: 200000
  block: 5
  figure_every: 5
  progress: true

fabric:                   # lightning.fabric.Fabric; the skill models and selectors are float64 throughout
  accelerator: cpu
  devices: 1
  precision: 32-true
