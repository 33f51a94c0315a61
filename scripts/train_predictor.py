"""Train the learned pedestrian predictor: ``cagefree predictors train`` (code in ``cagefree/predictors/train.py``)."""
from cagefree.predictors.train import main

if __name__ == "__main__":
    raise SystemExit(main())
