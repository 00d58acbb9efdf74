"""What a run is measured by: the metrics (`metrics`) and the figures (`plotting`, the only
module of the library that imports matplotlib)."""
