"""The whole LBMPC step as one compiled call (numba, no reference counting).

:meth:`lbmpc.mpc.controller.LBMPCController.step` in its default configuration — the
library's own :class:`~lbmpc.learning.dual_ekf.DualEKF`, the Riccati QP path, the learned
(or nominal) target, an input box that is U's or a
:class:`~lbmpc.mpc.limits.ThrustTiltLimit` —
calls the kernels of :mod:`lbmpc.mpc._kernels` and :mod:`lbmpc.mpc._riccati_kernels`
one after the other with a few lines of Python between them. Measured item by item
(``benchmarks/bench_scale.py`` part C), that Python cost as much as all the kernels but
the solver together. :func:`lbmpc_step` runs the same kernels, in the same order, on the
same arrays, in one call, so the step's results are those of the Python step bit for bit
(tested on closed loops): it is that sequence, not a second implementation of it.

It returns at the first thing that is not the usual step, so that the controller's
Python code does what it does there (the fallbacks, a projected set point, the messages):

* :data:`STEP_DONE`: the QP solved, its point checked, the command and the plan's
  snapshot written, the estimator updated (its flags in ``iout``).
* :data:`STEP_GENERAL`: nothing was written that the controller keeps (β's block and the
  learned model only into scratch arrays): the caller runs the general Python step. For a
  non-finite x̂, a set point that is not admissible (its projection is a QP), a singular
  target system (its least-squares fallback).
* :data:`STEP_FACTOR` (``phase`` :data:`PHASE_UNTIL_FACTOR`, for groups the solver factors
  by BLAS products, which a kernel without reference counting cannot call): committed up
  to the solve, the learned model moved; the caller factors it
  (``RiccatiQP.refactor_learned``) and calls again with :data:`PHASE_SOLVE`.
* :data:`STEP_SOLVED`: the learned model and the QP are up to date and solved, but some
  group failed, the point violates (15) or x̂ violates the rows no input moves: the caller
  goes on from the solver's result (the fallbacks), then updates the estimator itself.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from lbmpc._validation import FloatArray
from lbmpc.mpc import _kernels as _kern
from lbmpc.mpc import _riccati_kernels as _rk

__all__ = ["IOUT_LENGTH", "PHASE_ALL", "PHASE_SOLVE", "PHASE_UNTIL_FACTOR", "STATIC_ARRAYS",
           "STEP_DONE", "STEP_FACTOR", "STEP_GENERAL", "STEP_SOLVED", "lbmpc_step",
           "pack_arrays", "thrust_tilt_bounds"]

STEP_DONE, STEP_GENERAL, STEP_SOLVED, STEP_FACTOR = 0, 1, 2, 3
#: The parts of the step a call runs (``phase``).
PHASE_ALL, PHASE_UNTIL_FACTOR, PHASE_SOLVE = 0, 1, 2
#: ``iout``: model moved (0 no, 1 to a zero oracle, 2 yes), groups failed, first failure's status,
#: iterations, estimator flags.
IOUT_MOVED, IOUT_FAILED, IOUT_FIRST_BAD, IOUT_ITERS, IOUT_EKF = range(5)
IOUT_LENGTH = 5
#: ``fout``: the solver's objective, its largest row violation, the fixed rows' violation.
FOUT_OBJECTIVE, FOUT_VIOLATION, FOUT_FIXED = range(3)

# As the kernels it calls: no reference counting, nothing allocated (lbmpc.mpc._kernels).
_jit = njit(cache=True, nogil=True, error_model="numpy", _nrt=False)  # type: ignore[call-overload]


def _view_intrinsic(dtype: Any) -> Any:
    """An intrinsic ``view(address, shape)``: the C-ordered array of ``dtype`` and ``shape``
    at ``address``, with no owner (no MemInfo: the caller keeps the memory alive)."""

    @intrinsic
    def view(typingctx: Any, address: Any, shape: Any) -> Any:
        if not (isinstance(address, types.Integer) and isinstance(shape, types.UniTuple)
                and isinstance(shape.dtype, types.Integer)):
            return None
        arrty = types.Array(dtype, shape.count, "C")

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            addr, shp = args
            intp = context.get_value_type(types.intp)
            dims = [builder.extract_value(shp, i) for i in range(signature.args[1].count)]
            dims = [v if v.type == intp else builder.sext(v, intp) for v in dims]
            data_type = context.get_data_type(dtype)
            itemsize = context.get_constant(types.intp, context.get_abi_sizeof(data_type))
            strides = [itemsize] * len(dims)
            acc = itemsize
            for i in range(len(dims) - 1, -1, -1):
                strides[i] = acc
                acc = builder.mul(acc, dims[i])
            ary = context.make_array(arrty)(context, builder)
            context.populate_array(ary, data=builder.inttoptr(addr, data_type.as_pointer()),
                                   shape=cgutils.pack_array(builder, dims),
                                   strides=cgutils.pack_array(builder, strides),
                                   itemsize=itemsize, meminfo=None)
            return ary._getvalue()

        return arrty(address, shape), codegen

    return view


_float_view = _view_intrinsic(types.float64)
_int_view = _view_intrinsic(types.int64)

#: The arrays :func:`lbmpc_step` works on that stay from step to step, in the order of
#: its views: name, dtype (``f`` float64, ``i`` int64), ndim. In groups: the dual EKF
#: (``DualEKF.compiled_update_arguments``: ``dual_ekf_update``'s but y and u); the rows of
#: the input disturbance in Z (``DualEKF.disturbance_rows``); the input box (U's, the limit
#: law, ``law[0] < 0`` for none, its tilt inputs, scratch); the admissible set points
#: (θ_S: (rows, 0) for a U that is not a box); the oracle and the learned model (ABk_new:
#: scratch); the targets (``SteadyStateTarget.compiled_arguments``); the rows no input
#: moves and the Riccati solver (``RiccatiQP.compiled_solve_arguments``: fixed, head but
#: the θ weight, tail); the command's gain; this step's x̂, d̂, box, bound shift Δ and
#: target (the controller's buffers: the snapshot keeps their values for the info); x̂ and
#: Δ until the step is committed (scratch: the solver keeps the buffers as its step's data).
STATIC_ARRAYS: tuple[tuple[str, str, int], ...] = (
    ("Z", "f", 2),
    ("e_ABk", "f", 2),
    ("e_ABk0", "f", 2),
    ("P3", "f", 2),
    ("e_beta", "f", 1),
    ("C", "f", 2),
    ("K_hat", "f", 2),
    ("CtXi", "f", 2),
    ("Xi", "f", 2),
    ("Ups", "f", 2),
    ("beta_bounds", "f", 2),
    ("o_idx", "i", 2),
    ("e_scale", "f", 1),
    ("Pe", "f", 2),
    ("Pe_ss", "f", 2),
    ("W", "f", 2),
    ("R_meas", "f", 1),
    ("y_bounds", "f", 2),
    ("y_prev", "f", 1),
    ("ch", "i", 2),
    ("x_bounds", "f", 2),
    ("hist_y", "f", 2),
    ("hist_u", "f", 2),
    ("counters", "i", 1),
    ("zeta", "f", 1),
    ("fcfg", "f", 1),
    ("icfg", "i", 1),
    ("e_work", "f", 1),
    ("e_iwork", "i", 1),
    ("d_row", "i", 1),
    ("u_lo", "f", 1),
    ("u_hi", "f", 1),
    ("law", "f", 1),
    ("tilt", "i", 1),
    ("lim_lo", "f", 1),
    ("lim_hi", "f", 1),
    ("eff_lo", "f", 1),
    ("eff_hi", "f", 1),
    ("theta_F", "f", 2),
    ("theta_h", "f", 1),
    ("theta_S", "f", 2),
    ("beta_used", "f", 1),
    ("ABk0", "f", 2),
    ("o_param", "i", 1),
    ("o_row", "i", 1),
    ("o_col", "i", 1),
    ("o_scale", "f", 1),
    ("ABk_new", "f", 2),
    ("ABk_l", "f", 2),
    ("T_S", "f", 2),
    ("T_s0", "f", 1),
    ("T_work", "f", 1),
    ("T_Lambda", "f", 2),
    ("T_x0", "f", 1),
    ("T_Psi", "f", 2),
    ("T_u0", "f", 1),
    ("E", "f", 2),
    ("f_lo", "f", 1),
    ("f_hi", "f", 1),
    ("fS_lo", "f", 2),
    ("fS_hi", "f", 2),
    ("A0", "f", 3),
    ("B0", "f", 3),
    ("k0", "f", 2),
    ("Kp", "f", 3),
    ("Qw", "f", 3),
    ("Pw", "f", 3),
    ("Rw", "f", 3),
    ("S_idx", "i", 2),
    ("I_idx", "i", 2),
    ("T_idx", "i", 2),
    ("n_real", "i", 1),
    ("n_rows", "i", 1),
    ("rx_stage", "i", 2),
    ("rx", "f", 3),
    ("ru_stage", "i", 2),
    ("ru", "f", 3),
    ("rt", "f", 3),
    ("rlo", "f", 2),
    ("rhi", "f", 2),
    ("rSlo", "f", 3),
    ("rShi", "f", 3),
    ("gu", "f", 4),
    ("mu_idx", "i", 2),
    ("row_global", "i", 2),
    ("s_ABk", "f", 2),
    ("Al", "f", 3),
    ("Bl", "f", 3),
    ("kl", "f", 2),
    ("blocks", "f", 3),
    ("Sm", "f", 4),
    ("Hinv", "f", 4),
    ("Hzx", "f", 4),
    ("Kfb", "f", 4),
    ("Sk", "f", 3),
    ("zero_delta", "f", 1),
    ("n_act", "i", 1),
    ("act_row", "i", 2),
    ("act_side", "f", 2),
    ("lam", "f", 2),
    ("Zu", "f", 4),
    ("Zt", "f", 3),
    ("Smat", "f", 3),
    ("Lc", "f", 3),
    ("bounds", "f", 3),
    ("vals", "f", 2),
    ("w_u", "f", 3),
    ("w_th", "f", 2),
    ("u_unc", "f", 3),
    ("xb", "f", 3),
    ("xt", "f", 3),
    ("scratch", "f", 1),
    ("mu", "f", 1),
    ("yd", "f", 1),
    ("status", "i", 1),
    ("iters", "i", 1),
    ("objectives", "f", 1),
    ("violations", "f", 1),
    ("K", "f", 2),
    ("x_hat", "f", 1),
    ("d", "f", 1),
    ("lo_t", "f", 1),
    ("hi_t", "f", 1),
    ("delta", "f", 1),
    ("x_s", "f", 1),
    ("u_s", "f", 1),
    ("x_hat_w", "f", 1),
    ("delta_w", "f", 1),
)


def pack_arrays(arrays: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray] | None:
    """``(ptrs, dims)`` of :func:`lbmpc_step` for ``arrays`` in the order of
    :data:`STATIC_ARRAYS`: each one's address and shape (four entries each). None if one
    is not as listed there or not C-contiguous, aligned and writable (the kernel writes
    through the addresses: the caller keeps the arrays alive and in place)."""
    if len(arrays) != len(STATIC_ARRAYS):
        return None
    ptrs = np.zeros(len(arrays), dtype=np.int64)
    dims = np.zeros(4 * len(arrays), dtype=np.int64)
    for k, ((_, kind, ndim), a) in enumerate(zip(STATIC_ARRAYS, arrays, strict=True)):
        dtype = np.float64 if kind == "f" else np.int64
        if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.ndim == ndim
                and a.flags.c_contiguous and a.flags.aligned and a.flags.writeable):
            return None
        ptrs[k] = a.ctypes.data
        dims[4 * k : 4 * k + ndim] = a.shape
    return ptrs, dims


@_jit
def thrust_tilt_bounds(law: FloatArray, tilt: np.ndarray, d: FloatArray, lo: FloatArray,
                       hi: FloatArray) -> None:
    """:class:`lbmpc.mpc.limits.ThrustTiltLimit` at the input disturbance ``d``, its
    arithmetic in its order: ``law = (thrust input, hover command, thrust max, command
    max, reserve, tilt per command, min command)``, ``tilt`` the tilt inputs."""
    hover = max(law[1] - d[int(law[0])], 1e-9)
    ratio = (1.0 + law[4]) * hover / law[2]
    cmax = law[3]
    if ratio < 1.0:
        t = math.acos(math.sqrt(ratio))
        cmax = min(cmax, max(t / law[5], law[6]))
    else:
        cmax = law[6]
    for i in range(lo.shape[0]):
        lo[i] = -math.inf
        hi[i] = math.inf
    for j in range(tilt.shape[0]):
        lo[tilt[j]] = -cmax
        hi[tilt[j]] = cmax


@_jit
def lbmpc_step(
    # the controller's arrays, by address (pack_arrays of STATIC_ARRAYS)
    ptrs: np.ndarray, dims: np.ndarray,
    # the solver's θ weight; the target is the nominal one (no learned target)
    eps: float, nominal: bool,
    # flags and tolerances: the solver's model moved, the oracle was zero at the last β,
    # the input box moves; the controller's feasibility tolerance, the solver's primal
    # tolerance and iteration limit
    model_changed: bool, oracle_zero: bool, moving: bool, feas_tol: float, ptol: float,
    max_iter: int,
    # PHASE_ALL; PHASE_UNTIL_FACTOR (returns STEP_FACTOR before the solve if the learned
    # model moved, for the caller's BLAS factor), then PHASE_SOLVE (from the solve on)
    phase: int,
    # the measurement and the set point
    y: FloatArray, sp: FloatArray,
    # outputs (fresh arrays of the caller: the step's info keeps them)
    block: FloatArray, beta: FloatArray, u: FloatArray, snap: FloatArray, iout: np.ndarray,
    fout: FloatArray,
) -> int:
    """One LBMPC step (module notes); returns ``STEP_DONE``, ``STEP_GENERAL`` or
    ``STEP_SOLVED``."""
    # The controller's arrays (STATIC_ARRAYS), as views of their memory.
    Z = _float_view(ptrs[0], (dims[0], dims[1]))
    e_ABk = _float_view(ptrs[1], (dims[4], dims[5]))
    e_ABk0 = _float_view(ptrs[2], (dims[8], dims[9]))
    P3 = _float_view(ptrs[3], (dims[12], dims[13]))
    e_beta = _float_view(ptrs[4], (dims[16],))
    C = _float_view(ptrs[5], (dims[20], dims[21]))
    K_hat = _float_view(ptrs[6], (dims[24], dims[25]))
    CtXi = _float_view(ptrs[7], (dims[28], dims[29]))
    Xi = _float_view(ptrs[8], (dims[32], dims[33]))
    Ups = _float_view(ptrs[9], (dims[36], dims[37]))
    beta_bounds = _float_view(ptrs[10], (dims[40], dims[41]))
    o_idx = _int_view(ptrs[11], (dims[44], dims[45]))
    e_scale = _float_view(ptrs[12], (dims[48],))
    Pe = _float_view(ptrs[13], (dims[52], dims[53]))
    Pe_ss = _float_view(ptrs[14], (dims[56], dims[57]))
    W = _float_view(ptrs[15], (dims[60], dims[61]))
    R_meas = _float_view(ptrs[16], (dims[64],))
    y_bounds = _float_view(ptrs[17], (dims[68], dims[69]))
    y_prev = _float_view(ptrs[18], (dims[72],))
    ch = _int_view(ptrs[19], (dims[76], dims[77]))
    x_bounds = _float_view(ptrs[20], (dims[80], dims[81]))
    hist_y = _float_view(ptrs[21], (dims[84], dims[85]))
    hist_u = _float_view(ptrs[22], (dims[88], dims[89]))
    counters = _int_view(ptrs[23], (dims[92],))
    zeta = _float_view(ptrs[24], (dims[96],))
    fcfg = _float_view(ptrs[25], (dims[100],))
    icfg = _int_view(ptrs[26], (dims[104],))
    e_work = _float_view(ptrs[27], (dims[108],))
    e_iwork = _int_view(ptrs[28], (dims[112],))
    d_row = _int_view(ptrs[29], (dims[116],))
    u_lo = _float_view(ptrs[30], (dims[120],))
    u_hi = _float_view(ptrs[31], (dims[124],))
    law = _float_view(ptrs[32], (dims[128],))
    tilt = _int_view(ptrs[33], (dims[132],))
    lim_lo = _float_view(ptrs[34], (dims[136],))
    lim_hi = _float_view(ptrs[35], (dims[140],))
    eff_lo = _float_view(ptrs[36], (dims[144],))
    eff_hi = _float_view(ptrs[37], (dims[148],))
    theta_F = _float_view(ptrs[38], (dims[152], dims[153]))
    theta_h = _float_view(ptrs[39], (dims[156],))
    theta_S = _float_view(ptrs[40], (dims[160], dims[161]))
    beta_used = _float_view(ptrs[41], (dims[164],))
    ABk0 = _float_view(ptrs[42], (dims[168], dims[169]))
    o_param = _int_view(ptrs[43], (dims[172],))
    o_row = _int_view(ptrs[44], (dims[176],))
    o_col = _int_view(ptrs[45], (dims[180],))
    o_scale = _float_view(ptrs[46], (dims[184],))
    ABk_new = _float_view(ptrs[47], (dims[188], dims[189]))
    ABk_l = _float_view(ptrs[48], (dims[192], dims[193]))
    T_S = _float_view(ptrs[49], (dims[196], dims[197]))
    T_s0 = _float_view(ptrs[50], (dims[200],))
    T_work = _float_view(ptrs[51], (dims[204],))
    T_Lambda = _float_view(ptrs[52], (dims[208], dims[209]))
    T_x0 = _float_view(ptrs[53], (dims[212],))
    T_Psi = _float_view(ptrs[54], (dims[216], dims[217]))
    T_u0 = _float_view(ptrs[55], (dims[220],))
    E = _float_view(ptrs[56], (dims[224], dims[225]))
    f_lo = _float_view(ptrs[57], (dims[228],))
    f_hi = _float_view(ptrs[58], (dims[232],))
    fS_lo = _float_view(ptrs[59], (dims[236], dims[237]))
    fS_hi = _float_view(ptrs[60], (dims[240], dims[241]))
    A0 = _float_view(ptrs[61], (dims[244], dims[245], dims[246]))
    B0 = _float_view(ptrs[62], (dims[248], dims[249], dims[250]))
    k0 = _float_view(ptrs[63], (dims[252], dims[253]))
    Kp = _float_view(ptrs[64], (dims[256], dims[257], dims[258]))
    Qw = _float_view(ptrs[65], (dims[260], dims[261], dims[262]))
    Pw = _float_view(ptrs[66], (dims[264], dims[265], dims[266]))
    Rw = _float_view(ptrs[67], (dims[268], dims[269], dims[270]))
    S_idx = _int_view(ptrs[68], (dims[272], dims[273]))
    I_idx = _int_view(ptrs[69], (dims[276], dims[277]))
    T_idx = _int_view(ptrs[70], (dims[280], dims[281]))
    n_real = _int_view(ptrs[71], (dims[284],))
    n_rows = _int_view(ptrs[72], (dims[288],))
    rx_stage = _int_view(ptrs[73], (dims[292], dims[293]))
    rx = _float_view(ptrs[74], (dims[296], dims[297], dims[298]))
    ru_stage = _int_view(ptrs[75], (dims[300], dims[301]))
    ru = _float_view(ptrs[76], (dims[304], dims[305], dims[306]))
    rt = _float_view(ptrs[77], (dims[308], dims[309], dims[310]))
    rlo = _float_view(ptrs[78], (dims[312], dims[313]))
    rhi = _float_view(ptrs[79], (dims[316], dims[317]))
    rSlo = _float_view(ptrs[80], (dims[320], dims[321], dims[322]))
    rShi = _float_view(ptrs[81], (dims[324], dims[325], dims[326]))
    gu = _float_view(ptrs[82], (dims[328], dims[329], dims[330], dims[331]))
    mu_idx = _int_view(ptrs[83], (dims[332], dims[333]))
    row_global = _int_view(ptrs[84], (dims[336], dims[337]))
    s_ABk = _float_view(ptrs[85], (dims[340], dims[341]))
    Al = _float_view(ptrs[86], (dims[344], dims[345], dims[346]))
    Bl = _float_view(ptrs[87], (dims[348], dims[349], dims[350]))
    kl = _float_view(ptrs[88], (dims[352], dims[353]))
    blocks = _float_view(ptrs[89], (dims[356], dims[357], dims[358]))
    Sm = _float_view(ptrs[90], (dims[360], dims[361], dims[362], dims[363]))
    Hinv = _float_view(ptrs[91], (dims[364], dims[365], dims[366], dims[367]))
    Hzx = _float_view(ptrs[92], (dims[368], dims[369], dims[370], dims[371]))
    Kfb = _float_view(ptrs[93], (dims[372], dims[373], dims[374], dims[375]))
    Sk = _float_view(ptrs[94], (dims[376], dims[377], dims[378]))
    zero_delta = _float_view(ptrs[95], (dims[380],))
    n_act = _int_view(ptrs[96], (dims[384],))
    act_row = _int_view(ptrs[97], (dims[388], dims[389]))
    act_side = _float_view(ptrs[98], (dims[392], dims[393]))
    lam = _float_view(ptrs[99], (dims[396], dims[397]))
    Zu = _float_view(ptrs[100], (dims[400], dims[401], dims[402], dims[403]))
    Zt = _float_view(ptrs[101], (dims[404], dims[405], dims[406]))
    Smat = _float_view(ptrs[102], (dims[408], dims[409], dims[410]))
    Lc = _float_view(ptrs[103], (dims[412], dims[413], dims[414]))
    bounds = _float_view(ptrs[104], (dims[416], dims[417], dims[418]))
    vals = _float_view(ptrs[105], (dims[420], dims[421]))
    w_u = _float_view(ptrs[106], (dims[424], dims[425], dims[426]))
    w_th = _float_view(ptrs[107], (dims[428], dims[429]))
    u_unc = _float_view(ptrs[108], (dims[432], dims[433], dims[434]))
    xb = _float_view(ptrs[109], (dims[436], dims[437], dims[438]))
    xt = _float_view(ptrs[110], (dims[440], dims[441], dims[442]))
    scratch = _float_view(ptrs[111], (dims[444],))
    mu = _float_view(ptrs[112], (dims[448],))
    yd = _float_view(ptrs[113], (dims[452],))
    status = _int_view(ptrs[114], (dims[456],))
    iters = _int_view(ptrs[115], (dims[460],))
    objectives = _float_view(ptrs[116], (dims[464],))
    violations = _float_view(ptrs[117], (dims[468],))
    K = _float_view(ptrs[118], (dims[472], dims[473]))
    x_hat = _float_view(ptrs[119], (dims[476],))
    d = _float_view(ptrs[120], (dims[480],))
    lo_t = _float_view(ptrs[121], (dims[484],))
    hi_t = _float_view(ptrs[122], (dims[488],))
    delta = _float_view(ptrs[123], (dims[492],))
    x_s = _float_view(ptrs[124], (dims[496],))
    u_s = _float_view(ptrs[125], (dims[500],))
    x_hat_w = _float_view(ptrs[126], (dims[504],))
    delta_w = _float_view(ptrs[127], (dims[508],))
    n = x_hat_w.shape[0]
    m = u.shape[0]
    if phase == PHASE_SOLVE:
        model_changed = False  # factored by the caller
    else:
        # x̂[n], β[n] of the last update and d̂ (the controller's _estimate, _disturbance).
        for i in range(n):
            x_hat_w[i] = Z[i, 0]
        for i in range(beta.shape[0]):
            beta[i] = e_beta[i]
        finite_d = True
        for i in range(m):
            r = d_row[i]
            d[i] = Z[r, 0] if r >= 0 else 0.0
            if not math.isfinite(d[i]):
                finite_d = False
        if not finite_d:
            for i in range(m):
                d[i] = 0.0
        for i in range(n):
            if not math.isfinite(x_hat_w[i]):
                return STEP_GENERAL  # the fallbacks, with their messages
        for i in range(sp.shape[0]):
            if not math.isfinite(sp[i]):
                return STEP_GENERAL  # step() raises for it
        # This step's box and the bound shift Δ (_input_box), the set point (_admissible).
        if moving:
            if law[0] >= 0.0:
                thrust_tilt_bounds(law, tilt, d, lim_lo, lim_hi)
                _kern.input_box(u_lo, u_hi, lim_lo, lim_hi, d, lo_t, hi_t, eff_lo, eff_hi, delta_w)
            else:
                _kern.input_box(u_lo, u_hi, u_lo, u_hi, d, lo_t, hi_t, eff_lo, eff_hi, delta_w)
        else:
            for i in range(m):
                lo_t[i] = u_lo[i]
                hi_t[i] = u_hi[i]
            for i in range(delta_w.shape[0]):
                delta_w[i] = 0.0
        if not _kern.rows_hold_shifted(theta_F, theta_h, theta_S, delta_w, sp, 1e-9):
            return STEP_GENERAL  # the projection of the set point (a QP)
        # The learned model at β (_use_beta: learned_block), first into scratch arrays.
        moved = 0
        if _kern.beta_moved(beta, beta_used):
            moved = _kern.oracle_block(beta, ABk0, o_param, o_row, o_col, o_scale, block, ABk_new)
            ABk = ABk_new
        else:
            ABk = ABk_l
        # The target of the cost (12) (the controller's SteadyStateTarget).
        if nominal or moved == 1 or (moved == 0 and oracle_zero):
            _kern.nominal_target(T_Lambda, T_x0, T_Psi, T_u0, sp, x_s, u_s)
        elif not _kern.learned_target(ABk, T_S, T_s0, sp, x_s, u_s, T_work):
            return STEP_GENERAL  # the least-squares target
        # Committed from here on: the learned model, the solver's data, its working sets.
        iout[IOUT_MOVED] = moved
        for i in range(n):
            x_hat[i] = x_hat_w[i]
        for i in range(delta.shape[0]):
            delta[i] = delta_w[i]
        if moved:
            for i in range(beta.shape[0]):
                beta_used[i] = beta[i]
            for i in range(ABk_l.shape[0]):
                for j in range(ABk_l.shape[1]):
                    ABk_l[i, j] = ABk_new[i, j]
                    s_ABk[i, j] = ABk_new[i, j]
            model_changed = True
        if phase == PHASE_UNTIL_FACTOR and model_changed:
            return STEP_FACTOR  # the caller factors the model (BLAS), then PHASE_SOLVE
    dl = delta if moving else zero_delta
    fixed = _rk.fixed_violation(E, f_lo, f_hi, fS_lo, fS_hi, x_hat, dl)
    fout[FOUT_FIXED] = fixed
    n_failed, first_bad, it, objective, worst = _rk.solve_groups(
        A0, B0, k0, Kp, Qw, Pw, Rw, eps, S_idx, I_idx, T_idx, n_real, n_rows, rx_stage, rx,
        ru_stage, ru, rt, rlo, rhi, rSlo, rShi, gu, mu_idx, row_global, s_ABk,
        model_changed, Al, Bl, kl, blocks, Sm, Hinv, Hzx, Kfb, Sk, x_hat, x_s, u_s, sp, dl,
        ptol, max_iter, n_act, act_row, act_side, lam, Zu, Zt, Smat, Lc, bounds, vals, w_u,
        w_th, u_unc, xb, xt, scratch, mu, yd, status, iters, objectives, violations)
    iout[IOUT_FAILED] = n_failed
    iout[IOUT_FIRST_BAD] = first_bad
    iout[IOUT_ITERS] = it
    fout[FOUT_OBJECTIVE] = objective
    fout[FOUT_VIOLATION] = worst
    if n_failed != 0 or worst > feas_tol or not fixed <= feas_tol:
        return STEP_SOLVED
    # The command and the plan's snapshot, then the estimator with (y[n], u[n]).
    _kern.command_and_snapshot(mu, x_hat, x_s, u_s, sp, d, lo_t, hi_t, K, u, snap)
    iout[IOUT_EKF] = _kern.dual_ekf_update(
        Z, e_ABk, e_ABk0, P3, e_beta, y, u, C, K_hat, CtXi, Xi, Ups, beta_bounds, o_idx,
        e_scale, Pe, Pe_ss, W, R_meas, y_bounds, y_prev, ch, x_bounds, hist_y, hist_u,
        counters, zeta, fcfg, icfg, e_work, e_iwork)
    return STEP_DONE
