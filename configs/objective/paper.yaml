# @package _global_
# phi's objective as the paper trains it (Sec. 4, Algorithm 1, app. A.2): the latent forward
# model P, all B x B pairs, lr 1e-4, tau 0.005, a new phi (PyTorch's default init). These are the
# defaults of MultiStepSettings (pretrain_schema); this file only names them (objective=paper).
multi_step:
  targets: latent_model
  lr: 1e-4
  tau: 0.005
  init: torch               # the paper does not say; PyTorch's default, as this project used before
  partners:
    obstacle: 0.0
    obstacle_near: 0.0
    move: 0.0
  partner_rows: null
  partner_loss: null
