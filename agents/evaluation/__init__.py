"""The evaluation in the paper's terms and its report: grids of fixed gains and the best point
(:mod:`.baselines`), controller specs (:mod:`.controllers`), one episode of a tuner
(:mod:`.rollout`), statistics (:mod:`.metrics`) into typed rows (:mod:`.rows`), the pipeline
(:mod:`.pipeline`), the report and its plots (:mod:`.report`, :mod:`.plots`).
"""
