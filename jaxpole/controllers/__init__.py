"""Controllers: the init/act contract, model-based control, policy wrappers."""

from jaxpole.controllers.base import (
    Controller,
    make_constant,
    make_controller,
    make_linear_feedback,
)

__all__ = ["Controller", "make_constant", "make_controller", "make_linear_feedback"]
