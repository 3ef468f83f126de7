gr::constraint! {
    pub struct Kern;
    fields { h_ij (symmetric, metric), K, Gamma^i }
    R = ricci_scalar(metric);
}

fn main() {}
