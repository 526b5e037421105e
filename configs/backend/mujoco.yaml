# The MuJoCo Franka Panda cell of the task (the application builds it).
kind: mujoco
