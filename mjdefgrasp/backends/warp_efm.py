"""Three of MuJoCo Warp's effective-metric routines in cheaper forms with MuJoCo Warp's results.

Under the discrete integrator (which MuJoCo's flex elasticity needs) every step first solves
M̂ qacc_smooth = b by PCG, M̂ = M + h D + h² K the effective metric (`derivative.eff_solve`), then
the constraint solve, and each iteration of either multiplies a vector by M̂
(`derivative.eff_mul_m`). On the GPU these dominate a batch's step (README, Figures).

* The K product (`k_product`). MuJoCo Warp's `_eff_mul_diag_and_csr` runs one thread per (world,
  dof), each walking its CSR row of K: the 32 threads of a warp read 32 rows about 34 entries
  apart, every entry a memory transaction of its own; at 336 worlds of the 312-node box in contact
  it was 30.8 % of a step's GPU time on an H100. Here LANES threads read a row side by side and a
  tile reduction adds their partial sums, ROWS rows to a thread block. MuJoCo Warp's own launch
  keeps its diagonal term (the same launch, dim and arguments) and the K part follows as one tiled
  launch: the product changes by float32 summation order only.
* The M+K solve only where it is read (`solve_where_used`). With warm starts on, MuJoCo Warp's
  constraint solve starts a world that has constraint rows from qacc_warmstart and never reads its
  qacc_smooth (`solver._solve_init_dof`; noslip, the other reader, is off under the discrete
  integrator): the PCG's work for those worlds, every world with the hand in contact or the object
  on the platform, is thrown away. `eff_solve_where_used` leaves them out, so their steps are bit
  for bit MuJoCo Warp's, and starts the others from their previous solution where that is closer
  than MuJoCo Warp's 0, to MuJoCo Warp's stopping rule and cap.

* The product in one launch (`fused_product`; off by default, measured slower: see DEFAULT).
  MuJoCo Warp's M̂ product is a chain of launches each reading and writing the whole (nworld, nv)
  result: M's gather (`support.mul_m`), the diagonal and K term, then the tendon and actuator
  terms. Here M's row, the diagonal and K's row go into one coalesced launch (`fused_kernel`),
  then MuJoCo Warp's tendon and actuator terms: two launches fewer a product, which the
  constraint solve runs once an iteration. Its sums are the k_product form's to the bit wherever a
  row has K entries or actuator terms but not both (every row of a grasp scene: K acts on flex
  vertices, the actuators on the hand and platform).
* The preconditioner in one launch (`fused_prec`). MuJoCo Warp's CG preconditioner for a model
  with flex vertices beside other trees copies the residual, zeroes the vertex dofs, runs an LD
  solve over every block of the mass matrix (the vertex blocks with their zeroed right-hand
  sides included: three launches for the box's block sizes 1, 3 and 8) and then writes the
  vertex dofs' folded-diagonal (Jacobi) values. Here one thread per block does its own part
  (`_prec_blocks_kernel`): a vertex block its Jacobi values, a compact block its reciprocal
  diagonal, a dense block its Cholesky solve, in MuJoCo Warp's arithmetic. Six operations become
  one, once an iteration.

`install()` puts them into MuJoCo Warp for the process (module attributes that MuJoCo Warp looks
up at call time; pyproject keeps mujoco-warp on the 4.0 line these were read from), and
`backends.warp.put_warp_model` installs DEFAULT's; `restore()` gives MuJoCo Warp's own back, for a
benchmark's baseline. tests/test_warp_efm.py checks each against MuJoCo Warp's forms.
"""

from __future__ import annotations

import functools

import numpy as np
import warp as wp
from mujoco_warp._src import derivative
from mujoco_warp._src.types import (MJ_MINVAL, Q_LD_BLOCK_COMPACT, Q_LD_BLOCK_SPARSE, DeterminismType, DisableBit,
                                    EnableBit, IntegratorType, SolverType)

# what install() replaces, as MuJoCo Warp defines them
MUJOCO_WARP = dict(_eff_mul_diag_and_csr=derivative._eff_mul_diag_and_csr, eff_mul_m=derivative.eff_mul_m,
                    eff_solve=derivative.eff_solve, eff_prec=derivative.eff_prec)
FORMS = ("k_product", "solve_where_used", "fused_product", "fused_prec")
# what put_warp_model installs. fused_product is off: on an H200 (tools/profile_step.py --efm, one
# run) it made the 1,040-world step slower, 40.61 -> 42.74 ms, its kernel 11.72 ms a step where the
# three launches it replaces had taken about 9.6 on an H100 (0.9 + 0.7 + 8.0, by addition; README)
DEFAULT = dict(k_product=True, solve_where_used=True, fused_product=False, fused_prec=True)

LANES = 8  # threads reading one CSR row side by side: rows average ~34 entries for 3D flex stiffness
ROWS = 16  # rows per thread block (block of LANES * ROWS threads)


@functools.cache
def diagonal_kernel(check_skip: bool):
  """MuJoCo Warp's `_eff_mul_diag_and_csr` signature, its diagonal term only."""

  @wp.kernel(module="unique", enable_backward=False)
  def kernel(
      efm_K_rownnz: wp.array(dtype=int),
      efm_K_rowadr: wp.array(dtype=int),
      efm_K_colind: wp.array(dtype=int),
      efm_diag_in: wp.array2d(dtype=float),
      efm_K_val_in: wp.array2d(dtype=float),
      vec_in: wp.array2d(dtype=float),
      skip_in: wp.array(dtype=bool),
      res_out: wp.array2d(dtype=float),
  ):
    worldid, dofid = wp.tid()
    if wp.static(check_skip):
      if skip_in[worldid]:
        return
    res_out[worldid, dofid] += efm_diag_in[worldid, dofid] * vec_in[worldid, dofid]

  return kernel


@wp.func
def _k_row_partial(
    worldid: int,
    row: int,
    lane: int,
    lanes: int,
    nv: int,
    efm_K_rownnz: wp.array(dtype=int),
    efm_K_rowadr: wp.array(dtype=int),
    efm_K_colind: wp.array(dtype=int),
    efm_K_val_in: wp.array2d(dtype=float),
    vec_in: wp.array2d(dtype=float),
) -> float:
  """One lane's share of K's row `row` times vec: entries lane, lane + lanes, ... (0 past nv)."""
  partial = float(0.0)
  if row < nv:
    n = efm_K_rownnz[row]
    adr = efm_K_rowadr[row]
    for j in range(lane, n, lanes):
      partial += efm_K_val_in[worldid, adr + j] * vec_in[worldid, efm_K_colind[adr + j]]
  return partial


@functools.cache
def csr_kernel(check_skip: bool, lanes: int, rows: int):
  """res[w, r] += Σ_j K_val[w, rowadr[r] + j] · vec[w, colind[rowadr[r] + j]]: `lanes` threads a
  row, `rows` rows a block (launch_tiled over (nworld, ceil(nv / rows)), block_dim lanes · rows)."""

  @wp.kernel(module="unique", enable_backward=False)
  def kernel(
      nv: int,
      efm_K_rownnz: wp.array(dtype=int),
      efm_K_rowadr: wp.array(dtype=int),
      efm_K_colind: wp.array(dtype=int),
      efm_K_val_in: wp.array2d(dtype=float),
      vec_in: wp.array2d(dtype=float),
      skip_in: wp.array(dtype=bool),
      res_out: wp.array2d(dtype=float),
  ):
    worldid, blockid, thread = wp.tid()
    if wp.static(check_skip):
      if skip_in[worldid]:  # the same for the whole block: the reduction below sees every thread or none
        return
    row = blockid * rows + thread // lanes
    lane = thread % lanes
    partial = _k_row_partial(worldid, row, lane, lanes, nv, efm_K_rownnz, efm_K_rowadr, efm_K_colind, efm_K_val_in, vec_in)
    sums = wp.tile_sum(wp.tile_reshape(wp.tile(partial), shape=(rows, lanes)), axis=1)
    if lane == 0 and row < nv:
      res_out[worldid, row] += sums[thread // lanes]

  return kernel


def csr_launch(nv: int, rownnz, rowadr, colind, val, vec, skip, res, *, check_skip: bool,
               lanes: int = LANES, rows: int = ROWS) -> None:
  """Adds K · vec to res, shapes (nworld, nv) [K's units × vec's]."""
  lanes, rows = _tile_layout(vec.device, lanes, rows)
  wp.launch_tiled(
      csr_kernel(check_skip, lanes, rows),
      dim=(vec.shape[0], (nv + rows - 1) // rows),
      inputs=[nv, rownnz, rowadr, colind, val, vec, skip],
      outputs=[res],
      block_dim=lanes * rows,
  )


@functools.cache
def fused_kernel(check_skip: bool, lanes: int, rows: int):
  """res[w, r] = (Σ_k M[w, madr[k]] · vec[w, col[k]] + diag[w, r] · vec[w, r]) + (K · vec)[w, r]: MuJoCo
  Warp's `mul_m_kernel` and `_eff_mul_diag_and_csr` in one launch, `lanes` threads a row for K's
  entries (csr_kernel's layout and reduction), `rows` rows a block. M's row (one entry for a flex
  vertex, at most a tree's dofs for the rest) and the diagonal go to the row's first lane in
  mul_m_kernel's order, so the sums are the k_product form's to the bit: M + diag, then K."""

  @wp.kernel(module="unique", enable_backward=False)
  def kernel(
      nv: int,
      M_mulm_rowadr: wp.array(dtype=int),
      M_mulm_col: wp.array(dtype=int),
      M_mulm_madr: wp.array(dtype=int),
      efm_K_rownnz: wp.array(dtype=int),
      efm_K_rowadr: wp.array(dtype=int),
      efm_K_colind: wp.array(dtype=int),
      M_in: wp.array2d(dtype=float),
      efm_diag_in: wp.array2d(dtype=float),
      efm_K_val_in: wp.array2d(dtype=float),
      vec_in: wp.array2d(dtype=float),
      skip_in: wp.array(dtype=bool),
      res_out: wp.array2d(dtype=float),
  ):
    worldid, blockid, thread = wp.tid()
    if wp.static(check_skip):
      if skip_in[worldid]:  # the same for the whole block: the reduction below sees every thread or none
        return
    row = blockid * rows + thread // lanes
    lane = thread % lanes
    partial = _k_row_partial(worldid, row, lane, lanes, nv, efm_K_rownnz, efm_K_rowadr, efm_K_colind, efm_K_val_in, vec_in)
    sums = wp.tile_sum(wp.tile_reshape(wp.tile(partial), shape=(rows, lanes)), axis=1)
    if lane == 0 and row < nv:
      acc = float(0.0)
      for k in range(M_mulm_rowadr[row], M_mulm_rowadr[row + 1]):
        acc += M_in[worldid, M_mulm_madr[k]] * vec_in[worldid, M_mulm_col[k]]
      acc += efm_diag_in[worldid, row] * vec_in[worldid, row]
      res_out[worldid, row] = acc + sums[thread // lanes]

  return kernel


def _tile_layout(device, lanes: int = LANES, rows: int = ROWS) -> tuple[int, int]:
  # a CPU block is one thread wide (Warp's CPU tile semantics): there a row is a block's
  return (lanes, rows) if wp.get_device(device).is_cuda else (1, 1)


def fused_product_applies(m, d) -> bool:
  """Whether MuJoCo Warp's M̂ product for `m` is M's gather, the diagonal and K term, then the tendon
  and actuator terms and nothing else (derivative.eff_mul_m's other terms all absent), so that
  `fused_eff_mul_m` computes the same product."""
  return (m.opt.integrator == IntegratorType.DISCRETE and m.nefmK > 0 and d.M.ndim == 2 and m.nflexrodedge == 0
          and not m.has_flex_passive and not m.has_fluid and not m.has_non_simple_flex and m.flex_interp_assemblable
          and not (m.opt.enableflags & EnableBit.SLEEP))


def _fused_eff_mul_m(fallback):
  @functools.wraps(MUJOCO_WARP["eff_mul_m"])
  def eff_mul_m(m, d, res, vec, skip=None, efm_con=None, flex_scratch=None):
    if not fused_product_applies(m, d):
      return fallback(m, d, res, vec, skip=skip, efm_con=efm_con, flex_scratch=flex_scratch)
    check_skip = skip is not None
    skip_arr = skip if check_skip else m.body_is_free  # unread without check_skip, as in MuJoCo Warp
    lanes, rows = _tile_layout(vec.device)
    wp.launch_tiled(
        fused_kernel(check_skip, lanes, rows),
        dim=(d.nworld, (m.nv + rows - 1) // rows),
        inputs=[m.nv, m.M_mulm_rowadr, m.M_mulm_col, m.M_mulm_madr, m.efm_K_rownnz, m.efm_K_rowadr, m.efm_K_colind,
                d.M, d.efm_diag, d.efm_K_val, vec, skip_arr],
        outputs=[res],
        block_dim=lanes * rows,
    )
    # MuJoCo Warp's remaining terms, as derivative.eff_mul_m launches them
    det_atomics = bool(m.opt.deterministic & DeterminismType.ATOMICS)
    if m.ntendon:
      wp.launch(derivative._eff_mul_add_tendon(check_skip, m.max_ten_J_rownnz if det_atomics else 0, det_atomics),
                dim=(d.nworld, m.ntendon),
                inputs=[m.ten_J_rownnz, m.ten_J_rowadr, m.ten_J_colind, d.ten_J, d.efm_ts, vec, skip_arr], outputs=[res])
    if m.nactuator:
      wp.launch(derivative._eff_mul_add_actuator(check_skip, m.nv if det_atomics else 0, det_atomics),
                dim=(d.nworld, m.nactuator),
                inputs=[d.moment_rownnz, d.moment_rowadr, d.moment_colind, d.actuator_moment, d.efm_as, vec, skip_arr],
                outputs=[res])

  return eff_mul_m


# --- the preconditioner in one launch ------------------------------------------------------------

@wp.kernel(module="unique", enable_backward=False)
def _prec_blocks_kernel(
    block_start: wp.array(dtype=int),
    block_size: wp.array(dtype=int),
    block_covered: wp.array(dtype=bool),
    qLD_block_adr: wp.array(dtype=int),
    L_in: wp.array2d(dtype=float),
    D_in: wp.array2d(dtype=float),
    tw_diag_in: wp.array2d(dtype=float),
    vec_in: wp.array2d(dtype=float),
    res_out: wp.array2d(dtype=float),
):
  """One block of the mass matrix's block-diagonal factor per thread: a flex vertex block (covered)
  gets vec · tw_diag (derivative._eff_apply_covered_fold_diag), a compact block D · vec, a dense one
  the solve of its upper Cholesky factor Uᵀ U x = vec (smooth._small_cholesky_solve's order). A
  block reads its own entries of vec before it writes them, so res may be vec."""
  worldid, blk = wp.tid()
  start = block_start[blk]
  size = block_size[blk]
  if block_covered[blk]:
    for i in range(size):
      res_out[worldid, start + i] = vec_in[worldid, start + i] * tw_diag_in[worldid, start + i]
    return
  adr = qLD_block_adr[start]
  if adr == Q_LD_BLOCK_COMPACT:
    for i in range(size):
      res_out[worldid, start + i] = D_in[worldid, start + i] * vec_in[worldid, start + i]
    return
  for i in range(size):
    value = vec_in[worldid, start + i]
    for k in range(i):
      value -= L_in[worldid, adr + k * size + i] * res_out[worldid, start + k]
    res_out[worldid, start + i] = value / L_in[worldid, adr + i * size + i]
  for reverse_i in range(size):
    i = size - 1 - reverse_i
    value = res_out[worldid, start + i]
    for k in range(i + 1, size):
      value -= L_in[worldid, adr + i * size + k] * res_out[worldid, start + k]
    res_out[worldid, start + i] = value / L_in[worldid, adr + i * size + i]


_PREC_TABLE = "_warp_efm_prec_blocks"  # the Model attribute prepare_model sets


def prepare_model(m) -> None:
  """Builds `m`'s block table for the one-launch preconditioner (host arrays copied to m's device;
  none can be made inside a CUDA graph capture, so put_warp_model calls this first). A model whose
  blocks are not all dense or compact, or where a block mixes flex vertex dofs with others, gets
  none and MuJoCo Warp's preconditioner."""
  if hasattr(m, _PREC_TABLE):
    return
  table = None
  tiles = list(getattr(m, "M_tiles", ()) or ())
  if tiles and m.nefmdof > 0:
    covered = np.zeros(m.nv, bool)
    for i in m.efm_dofid.numpy():
      covered[i:i + 3] = True
    block_adr = m.qLD_block_adr.numpy()
    starts, sizes, kinds = [], [], []
    for tile in tiles:
      for start in tile.adr.numpy():
        starts.append(int(start))
        sizes.append(int(tile.size))
        kinds.append(covered[start:start + tile.size])
    whole = sum(sizes) == m.nv and len(set(starts)) == len(starts)
    clean = all(k.all() or not k.any() for k in kinds)
    dense_or_compact = all(block_adr[s] != Q_LD_BLOCK_SPARSE for s in starts)
    if whole and clean and dense_or_compact:
      device = m.qLD_block_adr.device
      table = (wp.array(np.array(starts, np.int32), dtype=int, device=device),
               wp.array(np.array(sizes, np.int32), dtype=int, device=device),
               wp.array(np.array([bool(k.all()) for k in kinds]), dtype=bool, device=device))
  setattr(m, _PREC_TABLE, table)


def fused_prec_applies(m, d, tw_diag) -> bool:
  """Whether MuJoCo Warp's eff_prec for `m` takes its covered-flex-dofs path (folded diagonal on
  the vertex dofs, the LD solve of the mass matrix's blocks on the rest) with blocks only, no rod
  twist and no sleeping, the path `_prec_blocks_kernel` computes in one launch."""
  return (tw_diag is not None and not m.efm0_active and m.nefmdof > 0 and 3 * m.nefmdof != m.nv
          and m.nflexrodedge == 0 and not (m.opt.enableflags & EnableBit.SLEEP)
          and d.qHLD.shape[1] == m.qLD_block_total and getattr(m, _PREC_TABLE, None) is not None)


@functools.wraps(MUJOCO_WARP["eff_prec"])
def fused_eff_prec(m, d, res, vec, x_scratch=None, tw_diag=None):
  if not hasattr(m, _PREC_TABLE) and not wp.get_device(vec.device).is_capturing:
    prepare_model(m)
  if not fused_prec_applies(m, d, tw_diag):
    return MUJOCO_WARP["eff_prec"](m, d, res, vec, x_scratch=x_scratch, tw_diag=tw_diag)
  block_start, block_size, block_covered = getattr(m, _PREC_TABLE)
  wp.launch(_prec_blocks_kernel, dim=(d.nworld, block_start.shape[0]),
            inputs=[block_start, block_size, block_covered, m.qLD_block_adr, d.qHLD, d.qHDiagInv, tw_diag, vec],
            outputs=[res])


def _coalesced_eff_mul_m(original):
  @functools.wraps(original)
  def eff_mul_m(m, d, res, vec, skip=None, efm_con=None, flex_scratch=None):
    original(m, d, res, vec, skip=skip, efm_con=efm_con, flex_scratch=flex_scratch)
    if m.opt.integrator == IntegratorType.DISCRETE and m.nefmK > 0:
      check_skip = skip is not None
      csr_launch(m.nv, m.efm_K_rownnz, m.efm_K_rowadr, m.efm_K_colind, d.efm_K_val, vec,
                 skip if check_skip else m.body_is_free, res, check_skip=check_skip)
      if m.opt.enableflags & EnableBit.SLEEP:  # MuJoCo Warp's product ends by zeroing sleeping dofs
        wp.launch(derivative._zero_sleeping_dofs, dim=(d.nworld, m.nv), inputs=[m.dof_treeid, d.tree_awake], outputs=[res])

  return eff_mul_m


def installed() -> dict[str, bool]:
  """Which of warp_efm's forms MuJoCo Warp runs in this process."""
  product = derivative.eff_mul_m
  return dict(k_product=product is not MUJOCO_WARP["eff_mul_m"],
              solve_where_used=derivative.eff_solve is not MUJOCO_WARP["eff_solve"],
              fused_product=getattr(product, "_warp_efm_fused", False),
              fused_prec=derivative.eff_prec is not MUJOCO_WARP["eff_prec"])


_chosen = False  # whether install() or restore() was called: install_default() then leaves the choice alone


def forms_without(off, base: dict[str, bool] = DEFAULT) -> dict[str, bool]:
  """install()'s arguments: `base`'s forms less those named in `off`, and less fused_product with
  k_product (it reads K as k_product does)."""
  off = set(off) | ({"fused_product"} if "k_product" in off else set())
  return {form: on and form not in off for form, on in base.items()}


def install_default() -> None:
  """The DEFAULT forms, unless this process already chose (a benchmark's MuJoCo Warp baseline calls
  restore() before it builds a batch); put_warp_model calls it."""
  if not _chosen:
    install(**DEFAULT)


def install(*, k_product: bool = True, solve_where_used: bool = True, fused_product: bool = False,
            fused_prec: bool = True) -> None:
  """Puts warp_efm's forms into MuJoCo Warp for the process: the coalesced K product
  (`k_product`), the M+K solve only where the constraint solve reads it (`solve_where_used`), the
  product's M, diagonal and K terms in one launch (`fused_product`, which reads K as k_product
  does, so needs it) and the preconditioner in one launch (`fused_prec`); a form left False is
  MuJoCo Warp's own; the defaults are DEFAULT's. Where a model is outside a form's conditions
  (`*_applies`), the call runs the form below it. Launches captured in a CUDA graph keep the form
  they were captured with."""
  if fused_product and not k_product:
    raise ValueError("fused_product reads K as k_product does: it needs k_product=True")
  restore()
  if k_product:
    derivative._eff_mul_diag_and_csr = diagonal_kernel
    product = _coalesced_eff_mul_m(MUJOCO_WARP["eff_mul_m"])
    if fused_product:
      product = _fused_eff_mul_m(product)
      product._warp_efm_fused = True
    derivative.eff_mul_m = product
  if solve_where_used:
    derivative.eff_solve = functools.wraps(MUJOCO_WARP["eff_solve"])(
        functools.partial(eff_solve_where_used, original=MUJOCO_WARP["eff_solve"]))
  if fused_prec:
    derivative.eff_prec = fused_eff_prec


def restore() -> None:
  """MuJoCo Warp's own product, solve and preconditioner."""
  global _chosen
  _chosen = True
  for name, value in MUJOCO_WARP.items():
    setattr(derivative, name, value)


def reset() -> None:
  """MuJoCo Warp's own forms until the next put_warp_model, which installs the default again."""
  global _chosen
  restore()
  _chosen = False


# --- the M+K solve only where the constraint solve reads it, warm-started -----------------------

@wp.kernel(module="unique", enable_backward=False)
def _constrained(nefc_in: wp.array(dtype=int), efm_done_out: wp.array(dtype=bool), efm_nsolving_out: wp.array(dtype=int)):
  """A world with constraint rows needs no qacc_smooth: done before the solve starts."""
  worldid = wp.tid()
  constrained = nefc_in[worldid] > 0
  efm_done_out[worldid] = constrained
  if constrained:
    wp.atomic_sub(efm_nsolving_out, 0, 1)


@wp.kernel(module="unique", enable_backward=False)
def _start_tiled(
    nv: int,
    rhs_in: wp.array2d(dtype=float),
    ax0_in: wp.array2d(dtype=float),
    efm_done_in: wp.array(dtype=bool),
    qacc_out: wp.array2d(dtype=float),
    efm_r_out: wp.array2d(dtype=float),
    efm_bn_out: wp.array(dtype=float),
    efm_rr_out: wp.array(dtype=float),
):
  """r = b − M̂ x0, x0 the previous step's qacc_smooth, where that start is better than 0
  (||r|| < ||b||); otherwise (a fork's stale row, a diverged world) MuJoCo Warp's cold start,
  x0 = 0 and r = b. A world already done gets qacc_smooth = 0 and r = 0 (never read)."""
  worldid, tid = wp.tid()
  block = wp.block_dim()
  if efm_done_in[worldid]:
    for dofid in range(tid, nv, block):
      qacc_out[worldid, dofid] = 0.0
      efm_r_out[worldid, dofid] = 0.0
    return
  bb = float(0.0)
  rr = float(0.0)
  for dofid in range(tid, nv, block):
    b = rhs_in[worldid, dofid]
    r = b - ax0_in[worldid, dofid]
    efm_r_out[worldid, dofid] = r
    bb += b * b
    rr += r * r
  bn = wp.tile_reduce(wp.add, wp.tile(bb, preserve_type=True))[0]
  rn = wp.tile_reduce(wp.add, wp.tile(rr, preserve_type=True))[0]
  warm = rn < bn  # False for NaN
  if not warm:  # the same for the whole block
    for dofid in range(tid, nv, block):
      efm_r_out[worldid, dofid] = rhs_in[worldid, dofid]
      qacc_out[worldid, dofid] = 0.0
  if tid == 0:
    efm_bn_out[worldid] = bn
    efm_rr_out[worldid] = wp.where(warm, rn, bn)


@wp.kernel(module="unique", enable_backward=False)
def _init_tiled(
    nv: int,
    opt_tolerance: wp.array(dtype=float),
    efm_r_in: wp.array2d(dtype=float),
    efm_z_in: wp.array2d(dtype=float),
    efm_bn_in: wp.array(dtype=float),
    efm_rr_in: wp.array(dtype=float),
    efm_p_out: wp.array2d(dtype=float),
    efm_rz_out: wp.array(dtype=float),
    efm_done_out: wp.array(dtype=bool),
    efm_nsolving_out: wp.array(dtype=int),
):
  """p = z, rz = r·z; a world whose start already meets MuJoCo Warp's stopping rule
  (||r||² < max(tol, 1e-5)² ||b||², `_pcg_pAp_step_and_check_tiled`), or whose b = 0, is done."""
  worldid, tid = wp.tid()
  if efm_done_out[worldid]:
    return
  block = wp.block_dim()
  rz = float(0.0)
  for dofid in range(tid, nv, block):
    z = efm_z_in[worldid, dofid]
    efm_p_out[worldid, dofid] = z
    rz += efm_r_in[worldid, dofid] * z
  rz_sum = wp.tile_reduce(wp.add, wp.tile(rz, preserve_type=True))[0]
  if tid == 0:
    efm_rz_out[worldid] = rz_sum
    tol = wp.max(opt_tolerance[worldid % opt_tolerance.shape[0]], 1e-5)
    bn = efm_bn_in[worldid]
    done = bn <= MJ_MINVAL or efm_rr_in[worldid] < tol * tol * bn
    efm_done_out[worldid] = done
    if done:
      wp.atomic_sub(efm_nsolving_out, 0, 1)


def solve_where_used_applies(m, d) -> bool:
  """Whether the constraint solve reads qacc_smooth only in worlds without constraint rows
  (mujoco_warp solver._solve_init_dof: with warm starts on, a world with rows starts from
  qacc_warmstart; noslip, the other reader, is off), and the model is on MuJoCo Warp's PCG path
  that eff_solve_where_used re-implements: flex stiffness, no sleeping trees, no rods, no
  atomics determinism (its LD scratch)."""
  return (m.opt.integrator == IntegratorType.DISCRETE and m.nefmK > 0 and m.nflexrodedge == 0
          and m.opt.solver in (SolverType.CG, SolverType.NEWTON) and m.opt.noslip_iterations == 0
          and not (m.opt.disableflags & DisableBit.WARMSTART) and d.njmax > 0 and m.opt.iterations > 0
          and not (m.opt.enableflags & EnableBit.SLEEP)
          and not (m.opt.disableflags & DisableBit.SPRING and m.opt.disableflags & DisableBit.DAMPER)
          and not (m.opt.deterministic & DeterminismType.ATOMICS))


def eff_solve_where_used(m, d, qacc, qfrc=None, *, original=None):
  """MuJoCo Warp's `eff_solve` (PCG on M̂ qacc = b: the discrete integrator's smooth
  acceleration) for the worlds whose constraint solve reads it, those without constraint rows,
  started from the previous step's solution where that is closer than 0.

  With warm starts on, MuJoCo Warp's constraint solve starts a world with constraint rows from
  qacc_warmstart and never reads its qacc_smooth (solver._solve_init_dof), so those worlds are
  left out of the PCG: their steps are bit for bit MuJoCo Warp's, their qacc_smooth is 0. The
  others keep MuJoCo Warp's stopping rule and iteration cap, so their answer meets the same
  tolerance. qacc: qacc_smooth [m/s² or rad/s²], shape (nworld, nv), read as the start."""
  if qfrc is not None or not solve_where_used_applies(m, d):
    return original(m, d, qacc, qfrc)
  nworld, nv = d.nworld, m.nv
  efm_r = wp.empty((nworld, nv), dtype=float)
  efm_z = wp.empty((nworld, nv), dtype=float)
  efm_p = wp.empty((nworld, nv), dtype=float)
  efm_Ap = wp.empty((nworld, nv), dtype=float)
  efm_rz = wp.empty(nworld, dtype=float)
  efm_bn = wp.empty(nworld, dtype=float)
  efm_rr = wp.empty(nworld, dtype=float)
  efm_done = wp.empty(nworld, dtype=bool)
  efm_nsolving = wp.empty(1, dtype=int)
  efm_iter = wp.empty(1, dtype=int)
  rhs = wp.empty((nworld, nv), dtype=float)
  wp.launch(derivative._eff_rhs, dim=(nworld, nv),
            inputs=[m.opt.enableflags, m.dof_treeid, d.tree_awake, d.qfrc_smooth, d.efm_c, d.efm_ca], outputs=[rhs])
  efm_nsolving.fill_(nworld)
  efm_iter.zero_()
  wp.launch(_constrained, dim=nworld, inputs=[d.nefc], outputs=[efm_done, efm_nsolving])
  efm_con, flex_scratch = derivative.eff_mul_m_scratch(m, d)
  derivative.eff_mul_m(m, d, efm_Ap, qacc, skip=efm_done, efm_con=efm_con, flex_scratch=flex_scratch)
  block = m.block_dim.eff_pcg
  wp.launch_tiled(_start_tiled, dim=nworld, inputs=[nv, rhs, efm_Ap, efm_done], outputs=[qacc, efm_r, efm_bn, efm_rr],
                  block_dim=block)
  derivative.eff_prec(m, d, efm_z, efm_r)
  wp.launch_tiled(_init_tiled, dim=nworld, inputs=[nv, m.opt.tolerance, efm_r, efm_z, efm_bn, efm_rr],
                  outputs=[efm_p, efm_rz, efm_done, efm_nsolving], block_dim=block)
  max_it = m.opt.iterations

  def iteration():  # MuJoCo Warp's PCG iteration (derivative.eff_solve's _pcg_iteration)
    derivative.eff_mul_m(m, d, efm_Ap, efm_p, skip=efm_done, efm_con=efm_con, flex_scratch=flex_scratch)
    wp.launch_tiled(derivative._pcg_pAp_step_and_check_tiled, dim=nworld,
                    inputs=[nv, m.opt.tolerance, efm_p, efm_Ap, efm_rz, efm_bn, efm_done],
                    outputs=[qacc, efm_r, efm_done, efm_nsolving], block_dim=block)
    derivative.eff_prec(m, d, efm_z, efm_r)
    wp.launch_tiled(derivative._pcg_beta_and_p_update_tiled, dim=nworld,
                    inputs=[nv, efm_r, efm_z, efm_rz, efm_done, max_it],
                    outputs=[efm_p, efm_rz, efm_nsolving, efm_iter], block_dim=block)
    if _pcg_tally is not None:
      _pcg_tally(efm_done)

  if wp.get_device().is_cuda and not m.opt.graph_conditional:
    for _ in range(max_it):
      iteration()
  else:
    # on the CPU device too (MuJoCo Warp runs a fixed loop there): eager, the loop reads its count
    # at no cost, and a recording keeps the loop as a loop; a world in contact then costs nothing
    wp.capture_while(efm_nsolving, while_body=iteration)


_pcg_tally = None  # a diagnostic hook for tools: called with efm_done after each PCG iteration
