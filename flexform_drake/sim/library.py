"""The compiled twin's shared library, loaded with ctypes: its C functions and float-array wrappers."""

from __future__ import annotations

import ctypes

import numpy as np

from flexform_drake.systems.lyapunov import LyapunovRates


class CompiledLibrary:
    """The loaded shared library on float arrays: ``rhs(x, e) -> ẋ``, ``signals(x, e)`` (every
    signal of the compiled part) and ``energy(x, e) -> LyapunovRates`` (U, U̇, U̇_ideal, scale).
    ``e``: the external input (values of the kept systems' outputs; None: zeros).

    The raw C functions, for callers that keep their own buffers (addresses as ints):
    ``rhs_function(x, xdot)``, ``eval_function(x, e, xdot, sig)`` (e, xdot, sig may be None),
    ``energy_function(x, e, out)`` (out: 5 doubles, the rates then the friction power) and
    ``advance_function(params, t0, t1)`` and ``advance_periods_function(params, k0, h, count, block)``
    (``sim/integrator_c.py``).
    """

    def __init__(self, path, num_states: int, external_size: int = 0, signal_size: int = 0):
        self.path = path
        self.num_states = num_states
        self.external_size = external_size
        self.signal_size = signal_size
        self._lib = ctypes.CDLL(str(path))
        self._rhs = self._lib.flexform_rhs
        self._rhs.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
        self._eval = self._lib.flexform_eval
        self._eval.argtypes = (ctypes.c_void_p,) * 4
        self._energy = self._lib.flexform_energy
        self._energy.argtypes = (ctypes.c_void_p,) * 3
        for f in (self._rhs, self._eval, self._energy):
            f.restype = None
        self._advance = self._optional("flexform_advance", ctypes.c_void_p, ctypes.c_double, ctypes.c_double)
        self._advance_periods = self._optional("flexform_advance_periods", ctypes.c_void_p, ctypes.c_double,
                                               ctypes.c_double, ctypes.c_int, ctypes.c_void_p)
        self._xdot = np.zeros(num_states)
        self._xdot_address = self._xdot.ctypes.data
        self._sig = np.zeros(max(signal_size, 1))
        self._out = np.zeros(5)

    def _optional(self, name: str, *argtypes):
        """The library's int-returning function ``name`` with ``argtypes``, or None if it has none."""
        function = getattr(self._lib, name, None)
        if function is not None:
            function.argtypes, function.restype = argtypes, ctypes.c_int
        return function

    @property
    def rhs_function(self):
        return self._rhs

    @property
    def eval_function(self):
        return self._eval

    @property
    def energy_function(self):
        return self._energy

    @property
    def advance_function(self):
        """``flexform_advance``, or None for a library built without it."""
        return self._advance

    @property
    def advance_periods_function(self):
        """``flexform_advance_periods``, or None for a library built without it."""
        return self._advance_periods

    def _x(self, x) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.num_states,):
            raise ValueError(f"x: expected {self.num_states} states, got shape {x.shape}")
        return x

    def _e(self, e):
        if e is None:
            return None
        e = np.ascontiguousarray(e, dtype=float)
        if e.shape != (self.external_size,):
            raise ValueError(f"e: expected {self.external_size} external inputs, got shape {e.shape}")
        return e

    def rhs(self, x, e=None) -> np.ndarray:
        """ẋ = f(x, e) (a view on a buffer reused by the next call)."""
        x, e = self._x(x), self._e(e)
        self._eval(x.ctypes.data, None if e is None else e.ctypes.data, self._xdot_address, None)
        return self._xdot

    def signals(self, x, e=None) -> np.ndarray:
        """Every signal of the compiled part at (x, e): leaf outputs, e, constants."""
        x, e = self._x(x), self._e(e)
        self._eval(x.ctypes.data, None if e is None else e.ctypes.data, None, self._sig.ctypes.data)
        return self._sig

    def energy(self, x, e=None) -> LyapunovRates:
        """LyapunovRates (U of eq. (29), ∂U/∂x · ẋ, -Σ k_D |q̇^a|² - friction power; scale) at (x, e)."""
        x, e = self._x(x), self._e(e)
        self._energy(x.ctypes.data, None if e is None else e.ctypes.data, self._out.ctypes.data)
        return LyapunovRates(*self._out[:4])
