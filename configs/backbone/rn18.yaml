# Perception backbone: torchvision ResNet-18, random init (11.2 M parameters), 512 features per image.
name: rn18      # backbone name the model builds (rn18 | rn50)
