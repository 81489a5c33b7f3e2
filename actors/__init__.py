"""The rollout side: the humanoid env, its batched and Gymnasium forms, and the Ray rollout actors."""
from motions.gl import choose_gl_backend

choose_gl_backend()  # MuJoCo reads MUJOCO_GL when first imported: before any module here imports it
