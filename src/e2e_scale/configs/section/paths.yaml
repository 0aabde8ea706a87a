# @package _global_
paths:
  root: ${oc.env:E2E_SCALE_ROOT,outputs}   # artifact root (folder); E2E_SCALE_ROOT overrides the default
