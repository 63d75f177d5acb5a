"""The built-in models of egotraj-bench (installed as `egotraj_bench.predictors`).

They are registered by name in `egotraj_bench/builtin.py` with lazy targets, so importing this
package imports no model code; learned models import torch when first made. Models depend on
the core (`egotraj_bench.predictor`), never the reverse.
"""
