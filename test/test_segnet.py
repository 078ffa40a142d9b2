import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dels3d_ros.core.datasets.format import Dataset  # noqa: E402
from dels3d_ros.core.models.lraspp import LRASPP, LRASPPConfig  # noqa: E402
from dels3d_ros.core.models.segnet import SegCNN, SegCNNConfig, class_fractions  # noqa: E402
from dels3d_ros.core.training.losses import segmentation_loss  # noqa: E402
from dels3d_ros.core.weights import WeightsError, init_from_narrower, save_weights  # noqa: E402


def _randomised(net):
    """Batch statistics and residual gains away from their initial values, as a trained net has them."""
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
        if net.prior_gain is not None:
            net.prior_gain.uniform_(-1.0, 1.0)
    return net.eval()


def test_the_output_changes_with_the_label_prior_and_the_fast_labels_are_the_scores_argmax():
    torch.manual_seed(0)
    net = _randomised(SegCNN())
    image = torch.rand(2, 3, 64, 80)
    prior = torch.randint(0, 30, (2, 64, 80))
    other = prior.clone()
    other[:, 20:40, 30:50] = 9                                       # a light pole appears in the map
    scores, moved = net(image, prior), net(image, other)
    assert scores.shape == (2, 30, 64, 80)
    assert not torch.allclose(scores[:, :, 20:40, 30:50], moved[:, :, 20:40, 30:50])
    for p in (prior, other):
        assert torch.equal(net.labels(image, p), net(image, p)[:, 1:].argmax(1) + 1)
    odd = torch.rand(1, 3, 63, 79)
    assert net.labels(odd, prior[:1, :63, :79]).shape == (1, 63, 79)
    with pytest.raises(ValueError, match="needs a label map"):
        net(image)
    with pytest.raises(ValueError, match="takes no label map"):
        SegCNN(SegCNNConfig(with_prior=False))(image, prior)


def test_the_label_embedding_is_the_one_hot_map_averaged_down():
    labels = torch.randint(0, 30, (2, 16, 12))
    onehot = torch.nn.functional.one_hot(labels, 30).permute(0, 3, 1, 2).float()
    expected = torch.nn.functional.adaptive_avg_pool2d(onehot, (8, 6)).permute(0, 2, 3, 1)
    assert torch.allclose(class_fractions(labels, 30, (8, 6)), expected)


def test_the_intermediate_heads_supervise_training_only_and_cost_nothing_at_inference():
    net = SegCNN()
    calls = []
    for head in (net.encoder_head, net.decoder_head):
        head.register_forward_hook(lambda *a: calls.append(1))
    image, prior = torch.rand(2, 3, 64, 80), torch.randint(0, 30, (2, 64, 80))
    scores, intermediate = net.train()(image, prior)
    assert len(calls) == 2 and [s.shape[-2:] for s in intermediate] == [(2, 3), (16, 20)]   # 1/32, 1/4
    assert segmentation_loss(scores, prior, intermediate) > segmentation_loss(scores, prior)
    calls.clear()
    net.eval()(image, prior)
    net.labels(image, prior)
    assert not calls


def test_unlabelled_pixels_do_not_count_in_the_loss():
    scores = torch.randn(1, 30, 8, 8)
    labels = torch.randint(1, 30, (1, 8, 8))
    holes = labels.clone()
    holes[0, :4] = 0
    changed = scores.clone()
    changed[0, :, :4] = torch.randn(30, 4, 8) * 10                   # anything at the unlabelled pixels
    assert torch.isclose(segmentation_loss(scores, holes), segmentation_loss(changed, holes))
    assert not torch.isclose(segmentation_loss(scores, labels), segmentation_loss(changed, labels))


def test_the_network_with_a_prior_overfits_one_tiny_batch(tiny_dataset):
    torch.manual_seed(0)
    ds = Dataset.load(tiny_dataset)
    r = ds.rounds[ds.split("test")[0]]
    size = (96, 80)
    images = [cv2.resize(ds.image(r.name, f), size, interpolation=cv2.INTER_AREA) for f in r.frames[:2]]
    truth = [cv2.resize(ds.labels(r.name, f), size, interpolation=cv2.INTER_NEAREST) for f in r.frames[:2]]
    image = torch.tensor(np.stack(images), dtype=torch.float32).permute(0, 3, 1, 2) / 255
    labels = torch.tensor(np.stack(truth), dtype=torch.int64)
    prior = labels.clone()
    prior[:, ::3] = 0                                                # a render with holes
    net = SegCNN().train()
    opt = torch.optim.NAdam(net.parameters(), lr=3e-3)
    first = None
    for _ in range(80):
        scores, intermediate = net(image, prior)
        loss = segmentation_loss(scores, labels, intermediate)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    accuracy = (net.labels(image, prior) == labels)[labels > 0].float().mean().item()
    assert loss.item() < 0.2 * first and accuracy > 0.9


def test_a_prior_model_starts_from_the_image_only_weights(tmp_path):
    torch.manual_seed(0)
    rgb = _randomised(SegCNN(SegCNNConfig(with_prior=False)))
    save_weights(tmp_path / "segnet.safetensors", rgb.state_dict(), {})
    net = SegCNN()
    fresh = init_from_narrower(net, tmp_path / "segnet.safetensors")
    assert fresh == ["prior.weight", "prior_gain", "refine_label.weight", "refine_prior.weight"]
    image, prior = torch.rand(1, 3, 64, 80), torch.randint(0, 30, (1, 64, 80))
    net.eval()
    assert (net(image, prior) - rgb(image)).abs().max() < 0.02      # only the residual's gain, softplus(-4)
    with pytest.raises(WeightsError, match="cannot start SegCNN"):
        save_weights(tmp_path / "other.safetensors", SegCNN(SegCNNConfig(stem_channels=16)).state_dict(), {})
        init_from_narrower(SegCNN(), tmp_path / "other.safetensors")


def test_lraspp_has_torchvisions_block_table_and_parameter_count():
    # torchvision's lraspp_mobilenet_v3_large (21 classes) has 3,221,538 parameters
    assert sum(p.numel() for p in LRASPP(LRASPPConfig(num_classes=21)).parameters()) == 3_221_538
    out = LRASPP().eval()(torch.rand(1, 3, 64, 80))
    assert out.shape == (1, 30, 64, 80)


def test_folding_the_batch_norms_keeps_every_network_s_outputs():
    from dels3d_ros.core.localization.inference import fold_batch_norms
    from dels3d_ros.core.models.pose_cnn import PoseCNN

    torch.manual_seed(0)
    image, labels = torch.rand(1, 3, 64, 80), torch.randint(0, 30, (1, 64, 80))
    for net, args in ((_randomised(SegCNN()), (image, labels)), (LRASPP().eval(), (image,)),
                      (PoseCNN().eval(), (image, labels))):
        with torch.no_grad():
            for m in net.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.running_var.uniform_(0.5, 2.0)
                    m.weight.uniform_(0.5, 1.5)
            before = net(*args)
            folded = fold_batch_norms(net)
            # all but the segment CNN's refinement norm, which follows a sum of three layers
            assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules()) <= 1
            assert torch.allclose(folded(*args), before, atol=1e-4, rtol=1e-4)
