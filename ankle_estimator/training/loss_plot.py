"""The loss curves of a training run as a PNG beside the model (matplotlib, Agg backend)."""
from pathlib import Path

DPI = 120


def plot_loss_curves(history: list, best_epoch: int, path: Path, title: str) -> Path:
    """Training and validation loss and MSE per epoch (``history``: the rows of
    :func:`ankle_estimator.training.train.train_model`), the kept epoch marked; writes ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    epochs = [row['epoch'] for row in history]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, key, name in zip(axes, ('loss', 'mse'), ('loss (MSE + NLL + KL)', 'MSE of the mean')):
        ax.plot(epochs, [row[f'train_{key}'] for row in history], label='training')
        ax.plot(epochs, [row[f'val_{key}'] for row in history], label='validation')
        ax.axvline(best_epoch, color='0.5', linestyle='--', linewidth=1,
                   label=f'kept: epoch {best_epoch}')
        ax.set_xlabel('epoch')
        ax.set_ylabel(f'{name} [normalized units]')
        ax.grid(alpha=0.3)
    axes[-1].legend(loc='upper left', bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, bbox_inches='tight')
    plt.close(fig)
    return path
