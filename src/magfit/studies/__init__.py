"""Studies: the simulator, the reproduction of Jeon & Lee (2018), method comparisons."""
