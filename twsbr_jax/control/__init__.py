"""Control laws behind one seam (`protocol.Controller`): the paper's law, an LQR baseline, and
the paper's gains."""
