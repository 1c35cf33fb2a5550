"""The paper's control library: the IPDT model, Kadam's tuning, the I + PI controller, the peer
methods, margins, metrics, loop simulation and prediction."""
