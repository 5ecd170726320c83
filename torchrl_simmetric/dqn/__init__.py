"""Double DQN + hindsight experience replay from TorchRL parts (paper Sec. 5.3, appendix A.3).

| module | holds |
|---|---|
| ``settings`` | :class:`DQNSettings`, the loop's settings |
| ``model`` | :class:`QNetwork`, :func:`make_q_actor`, :func:`rescale_latent` |
| ``buffer`` | the HER buffer for the loop, whole episodes in, minibatches out |
| ``evaluate`` | :func:`greedy_success_rate`, the training episodes' statistics |
| ``clock`` | :class:`Stopwatch`, the optional timing of the loop's parts |
| ``loop`` | the factories and :func:`train_dqn_her` |
| ``run`` | :func:`run_dqn_her` behind ``recipes/dqn_her.py`` (its config is read in ``config.py``) |
"""

from torchrl_simmetric.dqn.clock import Stopwatch
from torchrl_simmetric.dqn.evaluate import greedy_success_rate
from torchrl_simmetric.dqn.loop import make_dqn, train_dqn_her, train_loop
from torchrl_simmetric.dqn.model import QNetwork, make_q_actor, rescale_latent
from torchrl_simmetric.dqn.run import DQNRun, run_dqn_her
from torchrl_simmetric.dqn.settings import DQNSettings

__all__ = [
    "DQNRun",
    "DQNSettings",
    "QNetwork",
    "Stopwatch",
    "greedy_success_rate",
    "make_dqn",
    "make_q_actor",
    "rescale_latent",
    "run_dqn_her",
    "train_dqn_her",
    "train_loop",
]
