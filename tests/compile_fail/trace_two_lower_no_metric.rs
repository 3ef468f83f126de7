gr::constraint! {
    pub struct Kern;
    fields { K, A_ij (symmetric), S_i, V^i }
    X = A_ii;
}

fn main() {}
