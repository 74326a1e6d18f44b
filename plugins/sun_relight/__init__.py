"""sun_relight (thesis ch. 4): sun, buffers, estimate -> network, losses, data, train."""
