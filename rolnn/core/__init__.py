"""The method, independent of any system: the biorthogonal autoencoder and its manifold, the latent geometric
Lagrangian network, the RO-LNN model and its loss (eq. loss_RO_LNN), checkpoints, the generic training loop, and
the symbolic derivation of the pullback dynamics."""
