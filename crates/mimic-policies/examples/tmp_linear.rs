use std::time::Instant;
use burn::nn::LinearConfig;
use burn::tensor::{Device, Distribution, Tensor};
fn median(mut t: Vec<f64>) -> f64 { t.sort_by(f64::total_cmp); t[t.len() / 2] }
fn main() {
    let train = Device::flex().autodiff();
    for (rows, din, dout) in [(816, 256, 256), (816, 256, 1024), (816, 1024, 256), (800, 256, 256), (176, 256, 256)] {
        let layer = LinearConfig::new(din, dout).init(&train);
        let x = Tensor::<2>::random([rows, din], Distribution::Normal(0.0, 1.0), &train).require_grad();
        let up = Tensor::<2>::random([rows, dout], Distribution::Normal(0.0, 1.0), &train);
        let (mut f, mut b) = (Vec::new(), Vec::new());
        mimic_policies::on_pool(|| for _ in 0..15 {
            let t = Instant::now();
            let y = mimic_policies::fused::linear(&layer, x.clone());
            let _ = y.clone().into_data();
            let t1 = t.elapsed().as_secs_f64();
            let l = (y * up.clone()).sum();
            let t = Instant::now();
            let g = l.backward();
            let _ = x.grad(&g).unwrap().into_data();
            b.push(t.elapsed().as_secs_f64() * 1e3);
            f.push(t1 * 1e3);
        });
        let fl = 2.0 * (rows * din * dout) as f64;
        let (mf, mb) = (median(f), median(b));
        println!("{rows}x{din}->{dout}: fwd {mf:.3} ms ({:.0} GFLOP/s), bwd {mb:.3} ms ({:.0} GFLOP/s)", fl / mf / 1e6, 2.0 * fl / mb / 1e6);
    }
}
