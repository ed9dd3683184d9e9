"""The detector: YOLO pre/post-processing on onnxruntime, darknet to ONNX conversion, class labels, models."""
