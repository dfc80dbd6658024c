"""The laptop side: zone/anchor selection, drift, weights, LSTM gain, Cartographer I/O."""
