use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use std::time::Instant;
use uwdt_nn::model::weighted_cross_entropy;
use uwdt_nn::{Mode, Model, ModelConfig, Steps};
fn main() {
    let cfg = ModelConfig::default();
    let (k, [c, h, w]) = (cfg.context, cfg.grid);
    let batch = 16;
    let n = batch * k;
    let mut rng = ChaCha20Rng::seed_from_u64(0);
    let states: Vec<f32> = (0..n * c * h * w)
        .map(|_| rng.gen_range(-1.0..1.0))
        .collect();
    let states = Tensor::from_vec(states, (n, h, w, c), &Device::Cpu).unwrap();
    let steps = Steps {
        b: batch,
        k,
        rtg: vec![0.5; n],
        action_in: vec![1; n],
        timestep: (0..n).map(|i| (i % k) as u32).collect(),
        valid: vec![true; n],
    };
    let slots: Vec<u32> = (1..=n as u32).collect();
    let model = Model::new(cfg, 0).unwrap();
    if std::env::var("PHASES").is_ok() {
        for (n, ms) in uwdt_nn::encoder::phase_timings(320, 5).unwrap() {
            println!("{n:<28} {ms:8.2}");
        }
        return;
    }
    if std::env::var("TF_ONLY").is_ok() {
        let e = Tensor::zeros((n, 32), candle_core::DType::F32, &Device::Cpu).unwrap();
        let t0 = Instant::now();
        for _ in 0..30 {
            let l = model
                .logits(&e, &steps, &mut Mode::Train(&mut rng))
                .unwrap();
            let loss =
                weighted_cross_entropy(&l, &vec![0; n], &steps.valid, &vec![1.0; n]).unwrap();
            loss.backward().unwrap();
        }
        println!(
            "tf fwd+bwd {:.1} ms",
            t0.elapsed().as_secs_f64() * 1e3 / 30.0
        );
        return;
    }
    for it in 0..6 {
        let t0 = Instant::now();
        let mut mode = Mode::Train(&mut rng);
        let (e, _) = model.embed_slots(&states, &slots, &mut mode).unwrap();
        let t1 = Instant::now();
        let l = model.logits(&e, &steps, &mut mode).unwrap();
        let loss = weighted_cross_entropy(&l, &vec![0; n], &steps.valid, &vec![1.0; n]).unwrap();
        let t2 = Instant::now();
        let g = loss.backward().unwrap();
        let t3 = Instant::now();
        // transformer-only backward
        let e2 = e.detach();
        let l2 = model
            .logits(&e2, &steps, &mut Mode::Train(&mut rng))
            .unwrap();
        let loss2 = weighted_cross_entropy(&l2, &vec![0; n], &steps.valid, &vec![1.0; n]).unwrap();
        let t4 = Instant::now();
        let _g2 = loss2.backward().unwrap();
        let t5 = Instant::now();
        drop(g);
        if it > 0 {
            println!(
                "enc fwd {:.1}  tf fwd {:.1}  full bwd {:.1}  | tf fwd {:.1} tf bwd {:.1}",
                (t1 - t0).as_secs_f64() * 1e3,
                (t2 - t1).as_secs_f64() * 1e3,
                (t3 - t2).as_secs_f64() * 1e3,
                (t4 - t3).as_secs_f64() * 1e3,
                (t5 - t4).as_secs_f64() * 1e3
            );
        }
    }
}
#[allow(dead_code)]
fn phases() {}
