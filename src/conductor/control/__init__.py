"""Runtime control: cost model, selectors, prediction cache, risk, the controller."""
