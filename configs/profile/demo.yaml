# @package _global_
# The laptop study: the whole pipeline on 2 CPU cores (world of ~18 h, a frame every 5 s, 128x48 images).
run_name: demo                 # artifact folder prefix
