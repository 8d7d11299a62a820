"""Restoration: the backends' registry and classical healing, diffusion, depth models, the one way an ONNX file is opened (pure Python; `editor/restore_onnx.py` beside it)."""
