//! Gaussian diffusion: cosine schedule, respacing, DDPM and DDIM samplers with CFG.
