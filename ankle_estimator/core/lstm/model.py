"""The paper's LSTM: two stacked unidirectional LSTM layers of 50 units, dropout 0.2, a dense head
giving a Gaussian (mean, log-variance) per output, and the loss ``MSE + lambda * KL``.

All outputs are in normalized units (z-scores of the training targets); see :mod:`.io` for the
scales. Strictly causal: ``nn.LSTM`` is run forward in time only.
"""
import torch
from torch import nn

from .spec import LOGVAR_MAX, LOGVAR_MIN, OUTPUTS


class AnkleLSTM(nn.Module):
    """x (batch, time, n_inputs) -> mean, logvar (batch, time, n_outputs), (h, c)."""

    def __init__(self, n_inputs: int, n_outputs: int = len(OUTPUTS), hidden: int = 50,
                 layers: int = 2, dropout: float = 0.2):
        super().__init__()
        self.arch = dict(n_inputs=n_inputs, n_outputs=n_outputs, hidden=hidden, layers=layers,
                         dropout=dropout)
        self.lstm = nn.LSTM(n_inputs, hidden, num_layers=layers, dropout=dropout,
                            batch_first=True)
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(hidden, 2 * n_outputs)
        self.n_outputs = n_outputs

    def forward(self, x: torch.Tensor, state=None):
        h, state = self.lstm(x, state)
        out = self.head(self.drop(h))
        mean, logvar = out[..., :self.n_outputs], out[..., self.n_outputs:]
        return mean, logvar.clamp(LOGVAR_MIN, LOGVAR_MAX), state


def gaussian_kl(mean, logvar, prior_mean=0.0, prior_var=1.0):
    """KL( N(mean, exp(logvar)) || N(prior_mean, prior_var) ), elementwise."""
    var = logvar.exp()
    return 0.5 * ((var + (mean - prior_mean) ** 2) / prior_var - 1.0
                  - logvar + torch.log(torch.as_tensor(prior_var)))


def loss_terms(mean, logvar, target, weight, kl_lambda: float):
    """The training loss and its parts, averaged over the weighted samples and outputs.

    * ``mse``: MSE of the mean (the paper's data term; it alone trains the mean),
    * ``nll``: Gaussian NLL of the target under N(mean.detach(), exp(logvar)): trains the
      variance to the mean's actual squared error (heteroscedastic), without it pulling the mean,
    * ``kl``:  KL(N_t || N_prior) with the prior N(0, 1) in normalized units, i.e. the training
      population's distribution of each target; weighted by ``kl_lambda``.

    ``weight`` (batch, time) is 0 for padding / warm-up samples, 1 otherwise.
    """
    w = weight.unsqueeze(-1)
    denom = w.sum().clamp_min(1.0) * mean.shape[-1]
    err2 = (mean - target) ** 2
    mse = (w * err2).sum() / denom
    nll = (w * 0.5 * (logvar + err2.detach() * torch.exp(-logvar))).sum() / denom
    kl = (w * gaussian_kl(mean, logvar)).sum() / denom
    return {'loss': mse + nll + kl_lambda * kl, 'mse': mse, 'nll': nll, 'kl': kl}
