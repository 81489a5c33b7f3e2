"""MuJoCo's OpenGL backend, for the application's callers: the choice is motions.gl's, made when the
project's packages are first imported."""
from motions.gl import choose_gl_backend, current_gl_backend, say_gl_choice

__all__ = ["choose_gl_backend", "current_gl_backend", "say_gl_choice"]
