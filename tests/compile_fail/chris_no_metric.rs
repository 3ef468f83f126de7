gr::constraint! {
    pub struct Kern;
    fields { K, A_ij (symmetric), S_i, V^i }
    C_kij = chris_kij;
}

fn main() {}
