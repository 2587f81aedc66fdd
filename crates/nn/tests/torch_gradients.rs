//! uwdt's fused CNN encoder (convolutions, batch norm in training mode, ReLU, spatial
//! dropout, projection) against PyTorch on random inputs of the paper's exact shapes
//! (4 × 50 × 41 grid, channels 32/64/128, d = 32): the embeddings and every parameter's
//! gradient. Needs a Python with torch and numpy:
//!
//!     UWDT_TORCH_PYTHON=/path/to/python cargo test --release --test torch_gradients -- --ignored

use candle_core::{Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use std::path::Path;
use uwdt_nn::encoder::{encode, EncoderShape};
use uwdt_nn::BatchNormMode;

fn save(dir: &Path, name: &str, shape: &[usize], v: &[f32]) {
    let f = std::fs::File::create(dir.join(format!("{name}.npy"))).unwrap();
    uwdt_sim::npy::write(std::io::BufWriter::new(f), shape, v).unwrap();
}

fn load(dir: &Path, name: &str) -> Vec<f32> {
    uwdt_sim::npy::read(&dir.join(format!("{name}.npy")))
        .unwrap()
        .data
}

#[test]
#[ignore = "needs UWDT_TORCH_PYTHON (a Python with torch)"]
fn the_encoder_matches_pytorch_forward_and_gradients() {
    let python = std::env::var("UWDT_TORCH_PYTHON")
        .expect("set UWDT_TORCH_PYTHON to a Python with torch and numpy");
    let dir = std::env::temp_dir().join(format!("uwdt-torch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sh = EncoderShape {
        input: (50, 41, 4),
        channels: vec![32, 64, 128],
        kernel: 3,
        stride: 2,
        padding: 1,
        d: 32,
        eps: 1e-5,
    };
    let n = 12;
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(7);
    let mut uni =
        |len: usize, s: f32| -> Vec<f32> { (0..len).map(|_| rng.gen_range(-s..s)).collect() };
    let x = uni(n * 50 * 41 * 4, 1.0);
    save(&dir, "x", &[n, 50, 41, 4], &x);
    let lens = sh.param_lens().unwrap();
    let mut params = Vec::new();
    let mut cin = 4;
    let mut keeps = Vec::new();
    for (i, o) in [32usize, 64, 128].into_iter().enumerate() {
        let w = uni(9 * cin * o, (1.0 / (9.0 * cin as f32)).sqrt());
        let g: Vec<f32> = uni(o, 0.5).iter().map(|v| v + 1.0).collect();
        let b = uni(o, 0.5);
        save(&dir, &format!("w{i}"), &[3, 3, cin, o], &w);
        save(&dir, &format!("g{i}"), &[o], &g);
        save(&dir, &format!("b{i}"), &[o], &b);
        let keep: Vec<f32> = uni(n * o, 1.0)
            .iter()
            .map(|v| if *v < -0.8 { 0.0 } else { 1.0 / 0.9 })
            .collect();
        save(&dir, &format!("keep{i}"), &[n, o], &keep);
        keeps.push(keep);
        params.extend([w, g, b]);
        cin = o;
    }
    let flat = sh.flat().unwrap();
    params.push(uni(flat * 32, (1.0 / flat as f32).sqrt()));
    params.push(uni(32, 0.1));
    save(&dir, "pw", &[flat, 32], &params[9]);
    save(&dir, "pb", &[32], &params[10]);
    let r = uni(n * 32, 1.0);
    save(&dir, "r", &[n, 32], &r);
    let st = std::process::Command::new(&python)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../tools/reference/torch_encoder_grads.py"
        ))
        .args(["--dir", dir.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(st.success(), "the PyTorch reference failed");

    let dev = Device::Cpu;
    let vars: Vec<Var> = params
        .iter()
        .zip(&lens)
        .map(|(p, l)| Var::from_vec(p.clone(), *l, &dev).unwrap())
        .collect();
    let packed = Tensor::cat(&vars.iter().map(|v| v.as_tensor()).collect::<Vec<_>>(), 0).unwrap();
    let xt = Tensor::from_vec(x, (n, 50, 41, 4), &dev).unwrap();
    let modes = keeps
        .into_iter()
        .map(|keep| BatchNormMode::Train { keep })
        .collect();
    let (e, _) = encode(&xt, &packed, &sh, modes).unwrap();
    let rt = Tensor::from_vec(r, (n, 32), &dev).unwrap();
    let grads = (&e * &rt).unwrap().sum_all().unwrap().backward().unwrap();
    let worst = |ours: &[f32], theirs: &[f32]| -> f64 {
        assert_eq!(ours.len(), theirs.len());
        let scale = theirs
            .iter()
            .map(|v| v.abs() as f64)
            .fold(0.0, f64::max)
            .max(1e-12);
        ours.iter()
            .zip(theirs)
            .map(|(a, b)| (*a as f64 - *b as f64).abs() / scale)
            .fold(0.0, f64::max)
    };
    let out: Vec<f32> = e.flatten_all().unwrap().to_vec1().unwrap();
    let dev_out = worst(&out, &load(&dir, "out"));
    eprintln!("embeddings: max |uwdt - torch| / max |torch| = {dev_out:.2e}");
    assert!(dev_out < 1e-4);
    let names = [
        "w0", "g0", "b0", "w1", "g1", "b1", "w2", "g2", "b2", "pw", "pb",
    ];
    for (name, v) in names.iter().zip(&vars) {
        let g: Vec<f32> = grads.get(v.as_tensor()).unwrap().to_vec1().unwrap();
        let d = worst(&g, &load(&dir, &format!("grad_{name}")));
        eprintln!("gradient of {name}: max |uwdt - torch| / max |torch| = {d:.2e}");
        assert!(d < 1e-3, "{name}: {d}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
