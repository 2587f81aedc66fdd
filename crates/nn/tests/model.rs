//! Properties of the Decision Transformer: causality, padding, batch-norm modes,
//! gradients reaching every parameter, the loss on a hand-computed case, save → load,
//! the checkpoint names.

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use uwdt_nn::model::{distributions, weighted_cross_entropy};
use uwdt_nn::{Mode, Model, ModelConfig, Steps};

fn small() -> ModelConfig {
    ModelConfig {
        grid: [4, 12, 10],
        conv_channels: vec![8, 16],
        context: 6,
        ..ModelConfig::default()
    }
}

fn steps(b: usize, k: usize, seed: u64) -> Steps {
    let mut r = ChaCha20Rng::seed_from_u64(seed);
    Steps {
        b,
        k,
        rtg: (0..b * k).map(|_| r.gen_range(0.0..1.0)).collect(),
        action_in: (0..b * k).map(|_| r.gen_range(0..5)).collect(),
        timestep: (0..b * k).map(|i| (i % k) as u32).collect(),
        valid: vec![true; b * k],
    }
}

fn states(n: usize, cfg: &ModelConfig, seed: u64) -> Tensor {
    let mut r = ChaCha20Rng::seed_from_u64(seed);
    let [c, h, w] = cfg.grid;
    let v: Vec<f32> = (0..n * c * h * w).map(|_| r.gen_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, (n, h, w, c), &Device::Cpu).unwrap()
}

fn emb(n: usize, d: usize, seed: u64) -> Tensor {
    let mut r = ChaCha20Rng::seed_from_u64(seed);
    Tensor::from_vec(
        (0..n * d)
            .map(|_| r.gen_range(-1.0..1.0))
            .collect::<Vec<f32>>(),
        (n, d),
        &Device::Cpu,
    )
    .unwrap()
}

fn vals(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn a_future_token_never_changes_an_earlier_prediction() {
    let m = Model::new(small(), 1).unwrap();
    let (b, k, d, a) = (2, 6, 32, 5);
    let s = steps(b, k, 2);
    let e = emb(b * k, d, 3);
    let base = vals(&m.logits(&e, &s, &mut Mode::Eval).unwrap());
    // change step 3 of sequence 1: its return, its state, its action token
    let at = k + 3;
    let mut s2 = s.clone();
    s2.rtg[at] += 0.7;
    s2.action_in[at] = (s2.action_in[at] + 1) % 5;
    let mut ev = vals(&e);
    ev[at * d] += 1.0;
    let e2 = Tensor::from_vec(ev, (b * k, d), &Device::Cpu).unwrap();
    let got = vals(&m.logits(&e2, &s2, &mut Mode::Eval).unwrap());
    for step in 0..k {
        for seq in 0..b {
            let o = (seq * k + step) * a;
            let same = base[o..o + a] == got[o..o + a];
            let expect_same = seq == 0 || step < 3;
            assert_eq!(same, expect_same, "sequence {seq} step {step}");
        }
    }
    // the action token of step t does not reach the prediction of a_t
    let mut s3 = s.clone();
    s3.action_in[at] = (s.action_in[at] + 2) % 5;
    let got = vals(&m.logits(&e, &s3, &mut Mode::Eval).unwrap());
    let o = at * a;
    assert_eq!(base[o..o + a], got[o..o + a]);
    assert_ne!(base[o + a..o + 2 * a], got[o + a..o + 2 * a]);
}

#[test]
fn padding_slots_do_not_reach_valid_predictions() {
    let m = Model::new(small(), 4).unwrap();
    let (b, k, d, a) = (2, 6, 32, 5);
    let mut s = steps(b, k, 5);
    for i in 0..2 {
        s.valid[k + i] = false; // left padding of sequence 1
    }
    let e = emb(b * k, d, 6);
    let base = vals(&m.logits(&e, &s, &mut Mode::Eval).unwrap());
    let mut s2 = s.clone();
    let mut ev = vals(&e);
    for i in 0..2 {
        s2.rtg[k + i] = 9.0;
        s2.action_in[k + i] = 5;
        s2.timestep[k + i] = 40;
        for j in 0..d {
            ev[(k + i) * d + j] = 3.0;
        }
    }
    let e2 = Tensor::from_vec(ev, (b * k, d), &Device::Cpu).unwrap();
    let got = vals(&m.logits(&e2, &s2, &mut Mode::Eval).unwrap());
    assert_eq!(base[..k * a], got[..k * a]);
    assert_eq!(base[(k + 2) * a..], got[(k + 2) * a..]);
}

#[test]
fn batch_norm_uses_batch_statistics_only_in_training() {
    let cfg = ModelConfig {
        spatial_dropout: 0.0,
        ..small()
    };
    let mut m = Model::new(cfg.clone(), 7).unwrap();
    let x = states(6, &cfg, 8);
    let one = x.narrow(0, 0, 1).unwrap();
    let mut rng = ChaCha20Rng::seed_from_u64(0);
    // evaluation: an image's embedding does not depend on the rest of the batch
    let all = vals(&m.encode(&x, &mut Mode::Eval).unwrap().0);
    let alone = vals(&m.encode(&one, &mut Mode::Eval).unwrap().0);
    for (p, q) in all[..32].iter().zip(&alone) {
        assert!((p - q).abs() < 1e-5);
    }
    // training: it does (batch statistics), and the running statistics move
    let (tr_all, stats) = m.encode(&x, &mut Mode::Train(&mut rng)).unwrap();
    let (tr_two, _) = m
        .encode(&x.narrow(0, 0, 2).unwrap(), &mut Mode::Train(&mut rng))
        .unwrap();
    let (a, b) = (vals(&tr_all), vals(&tr_two));
    assert!(a[..32]
        .iter()
        .zip(&b[..32])
        .any(|(p, q)| (p - q).abs() > 1e-4));
    assert_eq!(stats.len(), 2);
    m.update_running_stats(&stats);
    let after = vals(&m.encode(&one, &mut Mode::Eval).unwrap().0);
    assert!(after.iter().zip(&alone).any(|(p, q)| (p - q).abs() > 1e-4));
}

#[test]
fn every_parameter_gets_a_gradient() {
    every_parameter_gets_a_gradient_in(small());
    every_parameter_gets_a_gradient_in(ModelConfig {
        return_token: false,
        ..small()
    });
}

fn every_parameter_gets_a_gradient_in(cfg: ModelConfig) {
    let m = Model::new(cfg.clone(), 9).unwrap();
    let (b, k) = (3, 6);
    let mut s = steps(b, k, 10);
    s.valid[0] = false;
    let slots: Vec<u32> = (0..b * k)
        .map(|i| if i == 0 { 0 } else { i as u32 })
        .collect();
    let x = states(b * k - 1, &cfg, 11);
    let mut rng = ChaCha20Rng::seed_from_u64(12);
    let mut mode = Mode::Train(&mut rng);
    let (e, _) = m.embed_slots(&x, &slots, &mut mode).unwrap();
    let logits = m.logits(&e, &s, &mut mode).unwrap();
    let targets: Vec<u32> = (0..b * k).map(|i| (i % 5) as u32).collect();
    let loss = weighted_cross_entropy(&logits, &targets, &s.valid, &vec![1.0; b * k]).unwrap();
    let g = loss.backward().unwrap();
    for (name, v) in m.params() {
        let n = g
            .get(v.as_tensor())
            .unwrap_or_else(|| panic!("{name} has no gradient"));
        let s = n
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(s > 0.0 && s.is_finite(), "{name}: |grad| = {s}");
    }
}

#[test]
fn weighted_cross_entropy_matches_a_hand_computation() {
    // logits of 2 slots (1 valid + 1 padding) and 1 more valid: log-softmax by hand
    let l = Tensor::from_vec(
        vec![0f32, 1.0, 2.0, 5.0, 5.0, 5.0, 1.0, 0.0, 0.0],
        (1, 3, 3),
        &Device::Cpu,
    )
    .unwrap();
    let lse = |v: &[f64]| v.iter().map(|x| x.exp()).sum::<f64>().ln();
    let lp0 = 2.0 - lse(&[0.0, 1.0, 2.0]);
    let lp2 = 0.0 - lse(&[1.0, 0.0, 0.0]);
    let got = weighted_cross_entropy(&l, &[2, 0, 1], &[true, false, true], &[1.5, 9.0, 0.5])
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let want = -(1.5 * lp0 + 0.5 * lp2) / 2.0;
    assert!((got as f64 - want).abs() < 1e-6, "{got} vs {want}");
    let d = distributions(&l).unwrap();
    assert!((d[1].1 - 3f64.ln()).abs() < 1e-9);
    assert!(weighted_cross_entropy(&l, &[0, 0, 0], &[false; 3], &[1.0; 3]).is_err());
}

#[test]
fn save_then_load_gives_identical_logits() {
    let cfg = small();
    let mut m = Model::new(cfg.clone(), 13).unwrap();
    let x = states(6, &cfg, 14);
    let mut rng = ChaCha20Rng::seed_from_u64(15);
    let (_, st) = m.encode(&x, &mut Mode::Train(&mut rng)).unwrap();
    m.update_running_stats(&st);
    let dir = std::env::temp_dir().join(format!("uwdt-nn-save-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    m.save(&path).unwrap();
    let m2 = Model::load(cfg.clone(), &path).unwrap();
    let s = steps(1, 6, 16);
    let slots: Vec<u32> = (1..=6).collect();
    let run = |m: &Model| {
        let (e, _) = m.embed_slots(&x, &slots, &mut Mode::Eval).unwrap();
        vals(&m.logits(&e, &s, &mut Mode::Eval).unwrap())
    };
    assert_eq!(run(&m), run(&m2));
    // another config's checkpoint is named as such
    let other = ModelConfig { d_model: 16, ..cfg };
    let e = Model::load(other, &path).err().unwrap().to_string();
    assert!(
        e.contains("model.safetensors") && e.contains("expected"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn checkpoint_names_and_shapes_are_those_models_were_saved_with() {
    // saved checkpoints load by these names: they must never change
    let cfg = ModelConfig {
        layers: 2,
        ..small()
    };
    let mut want: Vec<(String, Vec<usize>)> = Vec::new();
    let mut add = |name: &str, shape: &[usize]| want.push((name.to_string(), shape.to_vec()));
    for (i, (cin, o)) in [(4, 8), (8, 16)].into_iter().enumerate() {
        add(&format!("encoder.conv{i}.weight"), &[3, 3, cin, o]);
        for part in ["weight", "bias", "running_mean", "running_var"] {
            add(&format!("encoder.bn{i}.{part}"), &[o]);
        }
    }
    // the 12 × 10 grid becomes 6 × 5, then 3 × 3, of 16 channels
    add("encoder.proj.weight", &[3 * 3 * 16, 32]);
    add("encoder.proj.bias", &[32]);
    add("embed.rtg.weight", &[1, 32]);
    add("embed.rtg.bias", &[32]);
    add("embed.action", &[6, 32]);
    add("embed.timestep", &[64, 32]);
    add("embed.ln.weight", &[32]);
    add("embed.ln.bias", &[32]);
    for l in 0..2 {
        for (part, i, o) in [
            ("attn.qkv", 32, 96),
            ("attn.proj", 32, 32),
            ("mlp.fc", 32, 128),
            ("mlp.proj", 128, 32),
        ] {
            add(&format!("block{l}.{part}.weight"), &[i, o]);
            add(&format!("block{l}.{part}.bias"), &[o]);
        }
        for ln in ["ln1", "ln2"] {
            add(&format!("block{l}.{ln}.weight"), &[32]);
            add(&format!("block{l}.{ln}.bias"), &[32]);
        }
    }
    add("ln_f.weight", &[32]);
    add("ln_f.bias", &[32]);
    add("head.weight", &[32, 5]);
    add("head.bias", &[5]);
    want.sort();
    let m = Model::new(cfg, 0).unwrap();
    let mut got: Vec<(String, Vec<usize>)> = m
        .tensors()
        .unwrap()
        .into_iter()
        .map(|(name, t)| (name, t.dims().to_vec()))
        .collect();
    got.sort();
    assert_eq!(got, want);
    // the trainable ones are all but the running statistics
    assert_eq!(m.params().len(), want.len() - 4);
}

#[test]
fn the_bc_layout_ignores_returns_and_stays_causal() {
    let cfg = ModelConfig {
        return_token: false,
        ..small()
    };
    let m = Model::new(cfg, 1).unwrap();
    assert!(!m.params().contains_key("embed.rtg.weight"));
    let (b, k, d, a) = (2, 6, 32, 5);
    let s = steps(b, k, 2);
    let e = emb(b * k, d, 3);
    let base = vals(&m.logits(&e, &s, &mut Mode::Eval).unwrap());
    let mut s2 = s.clone();
    s2.rtg.iter_mut().for_each(|r| *r += 5.0);
    assert_eq!(base, vals(&m.logits(&e, &s2, &mut Mode::Eval).unwrap()));
    // a later state changes only its own and later predictions
    let at = k + 3;
    let mut ev = vals(&e);
    ev[at * d] += 1.0;
    let e2 = Tensor::from_vec(ev, (b * k, d), &Device::Cpu).unwrap();
    let got = vals(&m.logits(&e2, &s, &mut Mode::Eval).unwrap());
    for step in 0..k {
        for seq in 0..b {
            let o = (seq * k + step) * a;
            let same = base[o..o + a] == got[o..o + a];
            assert_eq!(same, seq == 0 || step < 3, "sequence {seq} step {step}");
        }
    }
}

/// Found by the fuzzer (`fuzz/`, target `train_toml`): a configuration that validated but
/// asked for billions of parameters (`conv_channels = [33, 64174]`, stride 1) exhausted
/// memory when the network was built. Every size is now bounded, and so is the total.
#[test]
fn oversized_networks_are_refused_before_anything_is_allocated() {
    let refused = |cfg: ModelConfig, field: &str| {
        let t0 = std::time::Instant::now();
        let e = Model::new(cfg, 0).err().expect("refused").to_string();
        assert!(e.contains(field), "{e}");
        assert!(t0.elapsed().as_secs() < 1, "refused at once");
    };
    refused(
        ModelConfig {
            conv_channels: vec![33, 64174],
            stride: 1,
            padding: 2,
            ..ModelConfig::default()
        },
        "conv_channels",
    );
    refused(
        ModelConfig {
            conv_channels: vec![2048, 2048],
            stride: 1,
            ..ModelConfig::default()
        },
        "parameters",
    );
    refused(
        ModelConfig {
            d_model: 4096,
            layers: 64,
            ..ModelConfig::default()
        },
        "d_model",
    );
    refused(
        ModelConfig {
            padding: usize::MAX / 2,
            ..ModelConfig::default()
        },
        "padding",
    );
    refused(
        ModelConfig {
            d_model: 1 << 20,
            ..ModelConfig::default()
        },
        "d_model",
    );
    // the paper's network is far inside the bounds
    assert!(Model::new(ModelConfig::default(), 0).is_ok());
}
