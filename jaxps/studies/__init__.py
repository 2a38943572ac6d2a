"""the thesis's two studies of the regularization of reward, each a grid in one jitted call."""
