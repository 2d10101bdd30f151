"""The shield's quadratic program (equation ``opt-1``), exact and compiled, with its modes and ladder.

For a state estimate ``x`` and a proposed inertial velocity ``u_p`` the shield solves

    minimize    ||u - u_p||^2                           over u = (vbar_x, vbar_y, w_z)
    subject to  G_i . u >= rb_i,   i = 1, 2, 3           (the barrier rows of a mode)
                -box <= u <= box

The package, each module importing only from those above it in this list:

- :mod:`shields.qp.exact`: exact arithmetic (error-free transformations, expansions, exact dot products,
  minors and determinants);
- :mod:`shields.qp.active_set`: the generic active-set QP ``min |z - z_p|^2, A z >= b`` with its KKT
  certificate and the recheck of an answer's rows;
- :mod:`shields.qp.rows`: the modes' rows and boxes (from :mod:`shields.margins`), normalised, and the
  checks the ladder decides with;
- :mod:`shields.qp.relaxed`: the solve of one mode's QP, hard or two-stage relaxed;
- :mod:`shields.qp.ladder`: the mode ladder (modes, memory bits, the capture rule, fallback), written once
  and used by both backends, and the result record of one projection;
- :mod:`shields.qp.batch`: the one-call entry points and the batch drivers.

tests/test_qp_numerics.py checks the answers against the exact optimum in rational arithmetic,
CLARABEL and daqp. This module re-exports the names the rest of the project uses.
"""

from shields.margins import ALPHA_CODES
from shields.qp.active_set import (CERT_TOL, DUAL_TOL, EXACT_EXPONENT, N_CONSTRAINTS, N_ENUM_IWORK, N_ENUM_WORK,
                                   PIVOT_TOL, PRIMAL_TOL, SETS_3, SETS_5, SIZES_3, SIZES_5, rows_hold, rows_hold_work,
                                   solve_enumerated, solve_enumerated_work)
from shields.qp.batch import (BATCH_CHUNK, INPUT_BAD_ACTION, INPUT_BAD_PORT, INPUT_BAD_STATE, N_PACKED_WORK,
                              RECORD_COPY_TYPES, project_batch, project_batch_parallel, project_packed, project_record,
                              project_record_copy, split_work)
from shields.qp.exact import all_finite, norm3
from shields.qp.ladder import (AUTO_LOCK, FALLBACK, MEM_ALL, MEM_CAPTURE, MEM_KEEPOUT, MEM_LOCK, N_OUTB, N_PROJ_BWORK,
                               N_PROJ_IWORK, N_PROJ_WORK, N_RES, OB_B1, OB_B2, OB_B3, OB_LOCK_CERT, OB_MEMORY, OB_TV,
                               OPTIMAL, RELAXED, RESULT, ResultIndex, STATUS_NAMES, ladder, new_work, project_one,
                               project_one_work, record_columns, result_active, result_b_block, result_fields,
                               result_lock_certified, result_memory, result_u, result_u_policy, set_correction)
from shields.qp.relaxed import N_QP_BWORK, N_QP_IWORK, N_QP_WORK, _polish_stage2, _solve_mode, moved_rows_in_band
from shields.qp.rows import (CAPTURE, KEEPOUT, MODE_NAMES, N_MODE_ROWS, N_ROW_VALUES, N_ROW_WORK, fallback_action,
                             lock_certified, mode_box, mode_rows, mode_rows_work, normalized_rows, normalized_rows_work,
                             port_ok, row_reachable, row_violation, split_rows, split_values)

__all__ = [
    "ALPHA_CODES", "AUTO_LOCK", "BATCH_CHUNK", "CAPTURE", "CERT_TOL", "DUAL_TOL", "EXACT_EXPONENT", "FALLBACK",
    "INPUT_BAD_ACTION", "INPUT_BAD_PORT", "INPUT_BAD_STATE", "KEEPOUT", "MEM_ALL", "MEM_CAPTURE", "MEM_KEEPOUT",
    "MEM_LOCK", "MODE_NAMES", "N_CONSTRAINTS", "N_ENUM_IWORK", "N_ENUM_WORK", "N_MODE_ROWS", "N_OUTB",
    "N_PACKED_WORK", "N_PROJ_BWORK", "N_PROJ_IWORK", "N_PROJ_WORK", "N_QP_BWORK", "N_QP_IWORK", "N_QP_WORK", "N_RES", "N_ROW_VALUES", "N_ROW_WORK",
    "OB_B1", "OB_B2", "OB_B3", "OB_LOCK_CERT", "OB_MEMORY", "OB_TV", "OPTIMAL", "PIVOT_TOL", "PRIMAL_TOL",
    "RECORD_COPY_TYPES", "RELAXED",
    "RESULT", "ResultIndex", "SETS_3", "SETS_5", "SIZES_3", "SIZES_5", "STATUS_NAMES",
    "all_finite", "fallback_action", "ladder", "lock_certified", "mode_box", "mode_rows", "mode_rows_work",
    "moved_rows_in_band", "new_work", "norm3", "normalized_rows", "normalized_rows_work", "port_ok", "project_batch",
    "project_batch_parallel", "project_one", "project_one_work", "project_packed",
    "project_record", "project_record_copy", "record_columns", "result_active", "result_b_block", "result_fields", "result_lock_certified",
    "result_memory", "result_u", "result_u_policy",
    "row_reachable", "row_violation", "rows_hold", "rows_hold_work", "set_correction", "solve_enumerated",
    "solve_enumerated_work", "split_rows", "split_values", "split_work",
]
