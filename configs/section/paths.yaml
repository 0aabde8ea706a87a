# @package _global_
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
paths:
  root: ${oc.env:E2E_SCALE_ROOT,outputs}  # artifact root; E2E_SCALE_ROOT overrides the default [folder]
