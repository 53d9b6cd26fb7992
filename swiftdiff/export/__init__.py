"""A trained model outside the torch path: the whole prediction as one traceable graph and its
ONNX export (`graph.py`), and ONNX Runtime as a runtime of the API, with its cache of exported
graphs and the probe that checks them against torch (`onnx_runtime.py`)."""
