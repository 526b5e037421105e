# Fabric loggers by name; the loop needs one TensorBoardLogger for its dashboards.
root_dir: ${out_dir}/tensorboard
loggers:
  tensorboard:
    _target_: lightning.fabric.loggers.TensorBoardLogger
    root_dir: ${logger.root_dir}
    name: online
    version: 0
    default_hp_metric: false
