"""An example model family for symoden-bench, installed from outside its source tree."""
