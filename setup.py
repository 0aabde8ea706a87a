"""The packages of the wheel: those under src/, and configs/ (with its group folders) as e2e_scale.configs
(pyproject.toml maps the folder; its TOML cannot add a mapped package to the packages it finds)."""

from setuptools import find_namespace_packages, find_packages, setup

CONFIGS = ["e2e_scale.configs", *(f"e2e_scale.configs.{p}" for p in find_namespace_packages("configs"))]
setup(packages=[*find_packages("src"), *CONFIGS])
