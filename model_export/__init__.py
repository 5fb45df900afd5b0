"""Offline side: mocap import, synthetic pigeon, CRBM training, evaluation and ONNX export."""
