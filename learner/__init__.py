"""The learner: the AMP algorithm (PPO and the discriminator) and, in learner.app, the application."""
from motions.gl import choose_gl_backend

choose_gl_backend()  # MuJoCo reads MUJOCO_GL when first imported: before any module here imports it
