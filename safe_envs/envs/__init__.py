"""One file per environment, in the style of Gymnasium classic control."""
