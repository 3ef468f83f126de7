gr::constraint! {
    pub struct Kern;
    fields { h_ij (symmetric, metric), g_ij (symmetric, metric) }
    X = h_ij g^ij;
}

fn main() {}
