"""yolo_store: persistent object map from YOLO detections on organized RGB-D clouds."""
