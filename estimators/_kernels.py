"""The estimator kernels' namespace: ``from . import _kernels as K`` and ``K.quat_mul``, ``K.S_Q``, ….

The helpers live in one module per concept; this module only gathers them under one short name for the kernels:

- ``estimators._jit``: the ``kernel`` / ``inline_kernel`` decorators (how every kernel is compiled);
- ``estimators._vecquat``: vectors, quaternions, ``wrap_pi`` (the code base's one angle wrap), the rotation
  kinematics (2.17), (2.18);
- ``estimators._attitude``: chapter 2, the attitude from single sensors ((2.5), (2.10)–(2.16));
- ``estimators._layout``: state layouts declared by name (``Layout``, ``Slot``), the common header ``S_*`` and
  output row ``O_*`` they generate, and the kernels that read and write them.
"""
from __future__ import annotations

from ._attitude import *  # noqa: F401,F403
from ._attitude import __all__ as _attitude_all
from ._jit import FAST, inline_kernel, kernel, uncounted_kernel  # noqa: F401
from ._layout import *  # noqa: F401,F403
from ._layout import __all__ as _layout_all
from ._vecquat import *  # noqa: F401,F403
from ._vecquat import __all__ as _vecquat_all

__all__ = ["FAST", "kernel", "inline_kernel", "uncounted_kernel", *_vecquat_all, *_attitude_all, *_layout_all]
