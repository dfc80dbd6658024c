"""Training of the drift predictor: expert demonstrations, LSTM, ONNX export."""
