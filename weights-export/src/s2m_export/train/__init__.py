"""Training: `prosody` pretrains the expressivity encoder, `denoiser` trains MDM (single
process, or DDP under torchrun), `progress` is the shared progress/ETA line."""
