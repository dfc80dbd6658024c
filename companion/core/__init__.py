"""The companion's pure core: zones, drift, weights, features, fusion cycle, predictor, loop."""
