from ssrl._mujoco_gl import default_headless_backend

# Before any test imports dm_control: pick EGL on a headless machine (a user's MUJOCO_GL wins).
default_headless_backend()
