"""s2m_export: PyTorch reference for s2m (ECAPA-TDNN prosody encoder, MDM denoiser, diffusion),
the one-file model export, a SeamlessExpressive encoder converter and the golden fixtures."""

__version__ = "0.1.0"
