//! Where an ACT training step goes, part by part: the forward and backward of the backbone, the
//! CVAE encoder, the transformer encoder and the decoder, each alone on inputs of the benchmark's
//! shapes (`mimic bench act`: width 256, feed-forward 1024, chunk 100, batch 8), the median of
//! `REPS` runs on a worker of the thread pool.
//!   cargo run --example act_parts -- [H W DIM FF REPS]
use std::time::Instant;

use burn::tensor::{Bool, Distribution, Tensor};
use mimic_policies::act::ActConfig;

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..2 {
        f();
    }
    let mut t = Vec::new();
    for _ in 0..reps {
        let s = Instant::now();
        f();
        t.push(s.elapsed().as_secs_f64());
    }
    1e3 * median(t)
}

fn main() {
    let a: Vec<usize> = std::env::args().skip(1).filter_map(|v| v.parse().ok()).collect();
    let arg = |i: usize, d: usize| a.get(i).copied().unwrap_or(d);
    let (h, w, dim, ff, reps) = (arg(0, 120), arg(1, 160), arg(2, 256), arg(3, 1024), arg(4, 9));
    let (b, chunk) = (8, 100);
    let config = ActConfig::new(14, 14).with_image_shape([3, h, w]).with_dim_model(dim).with_dim_feedforward(ff).with_chunk_size(chunk).with_n_action_steps(chunk);
    let device = mimic_policies::training_device();
    device.seed(0);
    let model = config.init(&device);
    let n = |shape: [usize; 3]| Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &device);
    let image = Tensor::<4>::random([b, 3, h, w], Distribution::Uniform(0.0, 1.0), &device);
    let tokens = (h.div_ceil(32)) * (w.div_ceil(32)) + 2;
    let memory_in = n([b, tokens, dim]).require_grad();
    let pos = n([1, tokens, dim]).expand([b, tokens, dim]);
    let actions = n([b, chunk, 14]);
    let pad = Tensor::<2, Bool>::from_data(burn::tensor::TensorData::new(vec![false; b * chunk], [b, chunk]), &device);
    let state = Tensor::<2>::random([b, 14], Distribution::Normal(0.0, 1.0), &device);
    mimic_policies::on_pool(|| {
        let backbone = model.backbone.as_ref().unwrap();
        let t = time(reps, || drop(backbone.forward(image.clone()).sum().backward()));
        println!("backbone        {t:8.2} ms");
        let pooled = Tensor::<4>::random([b, 64, h / 2, w / 2], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let up = Tensor::<4>::random([b, 64, h / 4, w / 4], Distribution::Normal(0.0, 1.0), &device);
        let t = time(reps, || drop((mimic_policies::pool::max_pool2d(pooled.clone(), 3, 2, 1) * up.clone()).sum().backward()));
        println!("  stem max pool {t:8.2} ms  (forward and backward)");
        let t = time(reps, || drop(mimic_policies::pool::max_pool2d(pooled.clone().detach(), 3, 2, 1)));
        println!("  its forward   {t:8.2} ms");
        let up_in = Tensor::<4>::random([b, 64, h / 2, w / 2], Distribution::Normal(0.0, 1.0), &device);
        let t = time(reps, || drop((pooled.clone() * up_in.clone()).sum().backward()));
        println!("  a product of its input's size {t:8.2} ms  (forward and backward)");
        let vae = model.vae.as_ref().unwrap();
        let t = time(reps, || {
            let (mu, lv) = vae.forward(Some(state.clone()), actions.clone(), pad.clone());
            drop((mu.sum() + lv.sum()).backward())
        });
        println!("vae encoder     {t:8.2} ms  ({} tokens, 4 layers, the last for the cls row)", chunk + 2);
        let t = time(reps, || drop(model.encoder.forward(memory_in.clone(), pos.clone(), None).sum().backward()));
        println!("encoder         {t:8.2} ms  ({tokens} tokens)");
        let memory = memory_in.clone();
        let t = time(reps, || drop(model.decoder.forward_zeros(model.decoder_pos.val().unsqueeze_dim::<3>(0), memory.clone(), pos.clone()).sum().backward()));
        println!("decoder         {t:8.2} ms  ({chunk} queries)");
        let layer = &model.vae.as_ref().unwrap().encoder.layers[0];
        let x = n([b, chunk + 2, dim]).require_grad();
        let p = n([b, chunk + 2, dim]);
        let t = time(reps, || drop(layer.forward(x.clone(), p.clone(), None).sum().backward()));
        println!("one enc layer   {t:8.2} ms  (at {} tokens)", chunk + 2);
        let t = time(reps, || drop(layer.self_attn.forward(x.clone(), x.clone(), x.clone(), None).sum().backward()));
        println!("  attention     {t:8.2} ms");
        let (x2, x3) = (n([b, chunk + 2, dim]).require_grad(), n([b, chunk + 2, dim]).require_grad());
        for (name, core) in [("fused", mimic_policies::attention::attention as fn(_, _, _, _, _, _, _) -> _), ("composed", mimic_policies::attention::attention_burn)] {
            let t = time(reps, || drop(core(x.clone(), x2.clone(), x3.clone(), 8, 0.17, None, Some((0.1, 5, 0))).sum().backward()));
            println!("  core {name:8} {t:8.2} ms");
        }
        let at = &layer.self_attn;
        let t = time(reps, || {
            let f = |l: &burn::nn::Linear| mimic_policies::fused::linear(l, x.clone()).sum();
            drop((f(&at.query) + f(&at.key) + f(&at.value) + f(&at.out)).backward())
        });
        println!("  its 4 linears {t:8.2} ms");
        let t = time(reps, || drop(layer.ff.forward(x.clone()).sum().backward()));
        println!("  feed-forward  {t:8.2} ms");
        let t = time(reps, || drop(mimic_policies::fused::layer_norm(&layer.norm1, x.clone(), 1e-5).sum().backward()));
        println!("  layer norm    {t:8.2} ms");
        let t = time(reps, || drop(mimic_policies::nn::dropout(&layer.dropout1, x.clone()).sum().backward()));
        println!("  dropout       {t:8.2} ms");
        let t = time(reps, || drop((x.clone() + p.clone()).sum().backward()));
        println!("  add           {t:8.2} ms");
        let t = time(reps, || drop(x.clone().sum().backward()));
        println!("  sum alone     {t:8.2} ms");
    });
}
