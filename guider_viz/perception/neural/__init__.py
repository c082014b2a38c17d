"""Neural backends of the two learned stages: U²-Net / U²-NetP saliency (torch) and FastSAM
segmentation (onnxruntime).

Nothing here imports torch or onnxruntime at import time; a backend asks for its extra when it is built.
"""
