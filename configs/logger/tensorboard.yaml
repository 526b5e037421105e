root_dir: ${out_dir}/tensorboard
