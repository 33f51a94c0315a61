"""Best-of-M ADE/FDE of the predictors: ``cagefree predictors`` (code in ``cagefree/predictors/evaluate.py``)."""
from cagefree.predictors.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
