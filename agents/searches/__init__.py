"""The CMA-ES references: one search loop (:mod:`.cma_search`) over the per-profile knot schedule
(:mod:`.schedule_opt`) and the curvature rule (:mod:`.rule_opt`).
"""
