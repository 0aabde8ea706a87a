# Perception backbone: torchvision ResNet-50, random init (~24 M parameters with its 2048->512 projection).
name: rn50      # backbone name the model builds (rn18 | rn50)
